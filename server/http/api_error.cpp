#include "http/api_error.h"

namespace voxeld::http {

int status_of(ErrorType type) {
  switch (type) {
    case ErrorType::InvalidRequest: return 400;
    case ErrorType::Authentication: return 401;
    case ErrorType::Forbidden: return 403;
    case ErrorType::NotFound: return 404;
    case ErrorType::Conflict: return 409;
    case ErrorType::PayloadTooLarge: return 413;
    case ErrorType::UriTooLong: return 414;
    case ErrorType::HeadersTooLarge: return 431;
    case ErrorType::UnsupportedMediaType: return 415;
    case ErrorType::Unprocessable: return 422;
    case ErrorType::TooManyRequests: return 429;
    case ErrorType::Unavailable: return 503;
    case ErrorType::InsufficientStorage: return 507;
    case ErrorType::Internal: return 500;
  }
  return 500;
}

const char* type_name(ErrorType type) {
  switch (type) {
    case ErrorType::InvalidRequest: return "invalid_request";
    case ErrorType::Authentication: return "authentication";
    case ErrorType::Forbidden: return "forbidden";
    case ErrorType::NotFound: return "not_found";
    case ErrorType::Conflict: return "conflict";
    case ErrorType::PayloadTooLarge: return "payload_too_large";
    case ErrorType::UriTooLong: return "uri_too_long";
    case ErrorType::HeadersTooLarge: return "headers_too_large";
    case ErrorType::UnsupportedMediaType: return "unsupported_media_type";
    case ErrorType::Unprocessable: return "unprocessable";
    case ErrorType::TooManyRequests: return "too_many_requests";
    case ErrorType::Unavailable: return "unavailable";
    case ErrorType::InsufficientStorage: return "insufficient_storage";
    case ErrorType::Internal: return "internal";
  }
  return "internal";
}

nlohmann::json error_body(ErrorType type, const std::string& message) {
  // A message can echo the request (a path, a file name, a bad line): a huge one is cut, never sent back whole.
  constexpr size_t kMaxMessage = 2000;
  std::string text = message;
  if (text.size() > kMaxMessage) {
    text = text.substr(0, kMaxMessage) + "... (cut at " + std::to_string(kMaxMessage) + " of " +
           std::to_string(message.size()) + " bytes)";
  }
  return {{"error", {{"code", status_of(type)}, {"type", type_name(type)}, {"message", text}}}};
}

}  // namespace voxeld::http
