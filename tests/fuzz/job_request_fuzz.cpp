// The job request JSON (POST /v1/jobs): parsed, normalised against data roots, a model directory and job ids
// (jobs/job_spec.h), and turned into its job steps. A request is accepted or refused with ApiError (a 4xx) or
// voxeld::Error; a JSON type error or anything else escaping would be the server's 500.
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "fuzz_support.h"
#include "http/api_error.h"
#include "http/data_roots.h"
#include "jobs/job_spec.h"

namespace {

// A data root holding one small KITTI tree (root/tree: a frame and ImageSets/val.txt) and an empty model
// directory, made once a process; the seeds name root/tree.
const std::filesystem::path kRoot = std::filesystem::temp_directory_path() / "voxeld-fuzz-root";

voxeld::jobs::SpecContext& context() {
  static voxeld::http::DataRoots* roots = [] {
    std::filesystem::create_directories(kRoot / "tree/training/velodyne");
    std::filesystem::create_directories(kRoot / "tree/ImageSets");
    std::filesystem::create_directories(kRoot / "models");
    std::ofstream(kRoot / "tree/training/velodyne/000000.bin", std::ios::binary) << std::string(16, '\0');
    std::ofstream(kRoot / "tree/ImageSets/val.txt") << "000000\n";
    return new voxeld::http::DataRoots({kRoot.string()});
  }();
  static voxeld::jobs::SpecContext c = [] {
    voxeld::jobs::SpecContext s;
    s.data_roots = roots;
    s.model_dir = (kRoot / "models").string();
    s.current_model = (kRoot / "models/served.ckpt").string();
    s.job_checkpoint = [](long id) -> std::string {
      throw voxeld::http::ApiError(voxeld::http::ErrorType::NotFound, "no job " + std::to_string(id));
    };
    return s;
  }();
  return c;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const nlohmann::json body = nlohmann::json::parse(voxeld::fuzz::text_of(data, size), nullptr, false);
  if (body.is_discarded()) return 0;  // the route answers 400 for JSON that does not parse
  try {
    const nlohmann::json request = voxeld::jobs::normalise_job_request(body, context());
    voxeld::jobs::job_commands(request, (kRoot / "job").string(), (kRoot / "datasets").string(), false, 1);
  } catch (const voxeld::http::ApiError&) {
  } catch (const voxeld::Error&) {
  }
  return 0;
}
