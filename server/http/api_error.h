// The server's one error type and the one place it becomes an HTTP status and a JSON body:
//   {"error": {"code": 404, "type": "not_found", "message": "..."}}
#pragma once

#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

namespace voxeld::http {

enum class ErrorType {
  InvalidRequest,        // 400: a body or parameter that cannot be parsed
  Authentication,        // 401: missing or wrong API key
  Forbidden,             // 403: a path outside the data roots
  NotFound,              // 404
  Conflict,              // 409: a state that forbids the request (a job already finished, ...)
  PayloadTooLarge,       // 413: body or point count over the limits
  UriTooLong,            // 414: a request line past the HTTP library's limit
  HeadersTooLarge,       // 431: headers over the byte or count limit
  UnsupportedMediaType,  // 415
  Unprocessable,         // 422: well-formed but invalid (a point cloud with NaN, a bad config value)
  TooManyRequests,       // 429: the job queue is full (with Retry-After)
  Unavailable,           // 503: no model yet, or the detection queue is full
  InsufficientStorage,   // 507: the disk (or a quota) is full: nothing of the request was stored
  Internal,              // 500
};

class ApiError : public std::runtime_error {
 public:
  ApiError(ErrorType type, const std::string& message, int retry_after_s = 0)
      : std::runtime_error(message), type_(type), retry_after_s_(retry_after_s) {}
  ErrorType type() const { return type_; }
  int retry_after_s() const { return retry_after_s_; }  // > 0: sent as Retry-After

 private:
  ErrorType type_;
  int retry_after_s_ = 0;
};

int status_of(ErrorType type);
const char* type_name(ErrorType type);
nlohmann::json error_body(ErrorType type, const std::string& message);

}  // namespace voxeld::http
