// Checkpoint I/O: a model's config, weights and training progress in one LibTorch archive, verified before load.
#include <filesystem>

#include "common/error.h"
#include "io/zip_archive.h"
#include "net/stages.h"

namespace voxeld {

namespace {

torch::Tensor string_tensor(const std::string& s) {
  auto t = torch::empty({static_cast<int64_t>(s.size())}, torch::kUInt8);
  std::memcpy(t.data_ptr<uint8_t>(), s.data(), s.size());
  return t;
}

std::string tensor_string(const torch::Tensor& t) {
  return std::string(reinterpret_cast<const char*>(t.data_ptr<uint8_t>()), static_cast<size_t>(t.numel()));
}

}  // namespace

void Detector::save(const std::string& path, const CheckpointMeta& meta, bool half_weights) const {
  torch::serialize::OutputArchive archive;
  archive.write("voxeld_format_version", torch::tensor({static_cast<int64_t>(kCheckpointFormatVersion)}));
  archive.write("voxeld_config", string_tensor(format_config(impl_->config)));
  archive.write("voxeld_notes", string_tensor(meta.notes));
  archive.write("voxeld_progress", torch::tensor({static_cast<int64_t>(meta.epoch), static_cast<int64_t>(meta.step),
                                                  static_cast<int64_t>(meta.world_size)}));
  // From the CPU whatever the device: a checkpoint loads on any machine.
  for (const auto& p : impl_->network->named_parameters()) {
    const torch::Tensor cpu = p.value().detach().to(torch::kCPU);
    archive.write("param." + p.key(), half_weights ? cpu.to(torch::kHalf) : cpu);
  }
  for (const auto& b : impl_->network->named_buffers()) archive.write("buffer." + b.key(), b.value().to(torch::kCPU));
  const std::string tmp = path + ".tmp";
  try {
    archive.save_to(tmp);
  } catch (const c10::Error& e) {
    throw io_error(tmp + ": cannot write checkpoint: " + e.what_without_backtrace());
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) throw io_error(path + ": cannot rename checkpoint into place: " + ec.message());
}

std::unique_ptr<Detector> Detector::load(const std::string& path, CheckpointMeta* meta) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw not_found(path + ": no such checkpoint");
  // Every record's bytes against its CRC-32 before LibTorch unpickles anything: it trusts sizes it reads there.
  verify_zip_archive(path);
  try {
    return load_verified(path, meta);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    // A damaged archive whose records still match their checksums (written so): a clear error, never a 500.
    throw invalid_input(path + ": not a loadable voxeld checkpoint (" + std::string(e.what()).substr(0, 200) + ")");
  }
}

std::unique_ptr<Detector> Detector::load_verified(const std::string& path, CheckpointMeta* meta) {
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
  } catch (const c10::Error& e) {
    throw invalid_input(path + ": damaged or not a voxeld checkpoint (" +
                        std::string(e.what_without_backtrace()).substr(0, 200) + ")");
  }
  torch::Tensor version, config_text, notes, progress;
  try {
    archive.read("voxeld_format_version", version);
    archive.read("voxeld_config", config_text);
  } catch (const c10::Error&) {
    throw invalid_input(path + ": not a voxeld checkpoint (no format version or config)");
  }
  if (version.item<int64_t>() != kCheckpointFormatVersion) {
    throw invalid_input(path + ": checkpoint format version " + std::to_string(version.item<int64_t>()) +
                        ", this voxeld reads version " + std::to_string(kCheckpointFormatVersion));
  }
  const DetectorConfig config = parse_config(tensor_string(config_text), path + " (embedded config)");
  auto detector = std::make_unique<Detector>(config);
  torch::NoGradGuard no_grad;
  // Weights and buffers alike: present, of the shape the embedded config builds.
  auto restore = [&](const std::string& kind, const std::string& key, torch::Tensor& target) {
    torch::Tensor stored;
    try {
      archive.read(kind + "." + key, stored);
    } catch (const c10::Error&) {
      throw invalid_input(path + ": " + kind + " " + key + " missing: the checkpoint does not match its config");
    }
    if (stored.sizes() != target.sizes()) {
      throw invalid_input(path + ": " + kind + " " + key + " has shape " + c10::str(stored.sizes()) +
                          ", the config needs " + c10::str(target.sizes()));
    }
    target.copy_(stored);
  };
  for (auto& p : detector->impl_->network->named_parameters()) restore("param", p.key(), p.value());
  for (auto& b : detector->impl_->network->named_buffers()) restore("buffer", b.key(), b.value());
  if (meta != nullptr) {
    try {
      archive.read("voxeld_notes", notes);
      archive.read("voxeld_progress", progress);
      meta->notes = tensor_string(notes);
      meta->epoch = static_cast<int>(progress[0].item<int64_t>());
      meta->step = static_cast<long>(progress[1].item<int64_t>());
      // Checkpoints from before data-parallel training hold two numbers: one rank.
      meta->world_size = progress.numel() > 2 ? static_cast<int>(progress[2].item<int64_t>()) : 1;
    } catch (const c10::Error&) {
      throw invalid_input(path + ": checkpoint without its notes or progress");
    }
  }
  return detector;
}

}  // namespace voxeld
