// A JSON request body as every route takes it (http/requests.h parse_json_body: nesting refused past
// kMaxJsonDepth while it parses), then walked the way handlers walk bodies: copied, normalised as a job request,
// dumped. A body nested 100,000 deep once overflowed the stack in such a copy (issue 29); anything but ApiError or
// voxeld::Error escaping, and any crash, is a finding.
#include <nlohmann/json.hpp>

#include "fuzz_support.h"
#include "http/api_error.h"
#include "http/requests.h"  // (httplib after Eigen: <resolv.h>'s `_res` macro breaks Eigen's headers)
#include "jobs/job_spec.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  httplib::Request req;
  req.body.assign(reinterpret_cast<const char*>(data), size);
  req.headers.emplace("Content-Type", "application/json");
  static const voxeld::http::DataRoots roots({});
  voxeld::jobs::SpecContext context;
  context.data_roots = &roots;
  context.job_checkpoint = [](long id) -> std::string {
    throw voxeld::http::ApiError(voxeld::http::ErrorType::NotFound, "no job " + std::to_string(id));
  };
  try {
    const nlohmann::json body = voxeld::http::parse_json_body(req);
    const nlohmann::json copy = body;  // recursive: bounded by the depth limit
    (void)copy.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    voxeld::jobs::normalise_job_request(body, context);
  } catch (const voxeld::http::ApiError&) {
  } catch (const voxeld::Error&) {
  }
  return 0;
}
