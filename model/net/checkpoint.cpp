// Checkpoint I/O: a model's config, weights and training progress in one LibTorch archive, verified before load.
#include <cstdio>
#include <filesystem>

#include "common/error.h"
#include "io/torch_pickle.h"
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

void Detector::save(const std::string& path, const CheckpointMeta& meta, bool half_weights,
                    const std::string& first_by_reference) const {
  namespace fs = std::filesystem;
  if (!first_by_reference.empty()) {
    if (impl_->partners.empty()) throw invalid_input(path + ": only an ensemble names its first model's file");
    std::error_code ec;
    if (fs::weakly_canonical(fs::absolute(first_by_reference).parent_path(), ec) !=
        fs::weakly_canonical(fs::absolute(path).parent_path(), ec))
      throw invalid_input(first_by_reference + ": a first model named by reference must lie in " +
                          fs::absolute(path).parent_path().string() + ", beside the checkpoint");
  }
  torch::serialize::OutputArchive archive;
  const int version = impl_->partners.empty() ? kCheckpointFormatVersion : kEnsembleCheckpointFormatVersion;
  archive.write("voxeld_format_version", torch::tensor({static_cast<int64_t>(version)}));
  archive.write("voxeld_notes", string_tensor(meta.notes));
  archive.write("voxeld_progress", torch::tensor({static_cast<int64_t>(meta.epoch), static_cast<int64_t>(meta.step),
                                                  static_cast<int64_t>(meta.world_size)}));
  // Each model's config and weights, the partner's under "member.1.": from the CPU whatever the device, so a
  // checkpoint loads on any machine.
  auto write_model = [&](const Impl& model, const std::string& prefix) {
    archive.write(prefix + "voxeld_config", string_tensor(format_config(model.config)));
    for (const auto& p : model.network->named_parameters()) {
      const torch::Tensor cpu = p.value().detach().to(torch::kCPU);
      archive.write(prefix + "param." + p.key(), half_weights ? cpu.to(torch::kHalf) : cpu);
    }
    for (const auto& b : model.network->named_buffers())
      archive.write(prefix + "buffer." + b.key(), b.value().to(torch::kCPU));
  };
  if (first_by_reference.empty()) {
    write_model(*impl_, "");
  } else {
    archive.write("voxeld_config", string_tensor(format_config(impl_->config)));
    archive.write("member.0.file", string_tensor(fs::path(first_by_reference).filename().string()));
    archive.write("member.0.fingerprint", string_tensor(record_fingerprint(verify_zip_archive(first_by_reference))));
  }
  for (size_t k = 0; k < impl_->partners.size(); ++k)
    write_model(*impl_->partners[k]->impl_, "member." + std::to_string(k + 1) + ".");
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
  // Every record's bytes against its CRC-32, and every size its pickle declares against its records, before
  // LibTorch unpickles anything: it trusts the sizes it reads there.
  const CheckpointArchive archive = verify_checkpoint_archive(path);
  try {
    return load_verified(path, archive, meta);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    // A damaged archive whose records still match their checksums (written so): a clear error, never a 500.
    throw invalid_input(path + ": not a loadable voxeld checkpoint (" + std::string(e.what()).substr(0, 200) + ")");
  }
}

std::unique_ptr<Detector> Detector::load_verified(const std::string& path, const CheckpointArchive& verified,
                                                  CheckpointMeta* meta) {
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(verified.file_bytes.data(), verified.file_bytes.size());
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
  const int64_t v = version.item<int64_t>();
  if (v != kCheckpointFormatVersion && v != kEnsembleCheckpointFormatVersion) {
    throw invalid_input(path + ": checkpoint format version " + std::to_string(v) + ", this voxeld reads versions " +
                        std::to_string(kCheckpointFormatVersion) + " and " +
                        std::to_string(kEnsembleCheckpointFormatVersion));
  }
  torch::NoGradGuard no_grad;
  // One model from its records under `prefix`: weights and buffers alike present, of the shape its config builds.
  auto read_model = [&](const std::string& prefix, const torch::Tensor& text) {
    const std::string member = prefix.empty() ? "" : " (" + prefix.substr(0, prefix.size() - 1) + ")";
    const DetectorConfig config = parse_config(tensor_string(text), path + member + " (embedded config)");
    // The file's weights bound the network its config may build: nothing is allocated for a config it cannot fill.
    uint64_t stored = 0;
    for (const TensorDeclaration& t : verified.tensors)
      if (t.name.rfind(prefix + "param.", 0) == 0) stored += t.numel();
    if (config.rpn_weight_lower_bound() > stored)
      throw invalid_input(path + member + ": its config needs at least " +
                          std::to_string(config.rpn_weight_lower_bound()) + " weights, the file holds " +
                          std::to_string(stored));
    auto detector = std::make_unique<Detector>(config);
    auto restore = [&](const std::string& kind, const std::string& key, torch::Tensor& target) {
      torch::Tensor stored;
      try {
        archive.read(prefix + kind + "." + key, stored);
      } catch (const c10::Error&) {
        throw invalid_input(path + member + ": " + kind + " " + key +
                            " missing: the checkpoint does not match its config");
      }
      if (stored.sizes() != target.sizes()) {
        throw invalid_input(path + member + ": " + kind + " " + key + " has shape " + c10::str(stored.sizes()) +
                            ", the config needs " + c10::str(target.sizes()));
      }
      target.copy_(stored);
    };
    for (auto& p : detector->impl_->network->named_parameters()) restore("param", p.key(), p.value());
    for (auto& b : detector->impl_->network->named_buffers()) restore("buffer", b.key(), b.value());
    return detector;
  };
  std::unique_ptr<Detector> detector;
  CheckpointArchive first;
  const std::string sibling =
      v == kEnsembleCheckpointFormatVersion ? first_member_file(path, verified, &first) : std::string();
  if (!sibling.empty()) {
    // The first model from the file beside this one (checked by first_member_file).
    detector = load_verified(sibling, first, nullptr);
    // Compared as configs, not as text: a config written before a key existed reads with that key's default.
    if (detector->ensemble_size() != 1 ||
        format_config(detector->config()) != format_config(parse_config(tensor_string(config_text), path)))
      throw invalid_input(path + ": its first model " + sibling + " is not the model it names");
  } else {
    detector = read_model("", config_text);
  }
  if (v == kEnsembleCheckpointFormatVersion) {
    torch::Tensor partner_config;
    try {
      archive.read("member.1.voxeld_config", partner_config);
    } catch (const c10::Error&) {
      throw invalid_input(path + ": an ensemble checkpoint without its second model's config");
    }
    detector = ensemble(std::move(detector), read_model("member.1.", partner_config));
  }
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
