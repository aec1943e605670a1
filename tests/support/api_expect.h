// The server's JSON error body, checked: the status, the body's own code, and a fragment of its message.
#pragma once

#include <gtest/gtest.h>
#include <httplib.h>

#include <cstdlib>
#include <nlohmann/json.hpp>
#include <string>

namespace voxeld::testing {

// The message of a JSON error body (the whole body where it is none).
inline std::string message_of(const httplib::Result& r) {
  const nlohmann::json body = nlohmann::json::parse(r->body, nullptr, false);
  return body.is_object() && body.contains("error") ? body["error"]["message"].get<std::string>() : r->body;
}

// The status of a raw HTTP/1.1 response (0 where it is none).
inline int status_of(const std::string& response) {
  return response.rfind("HTTP/1.1 ", 0) == 0 ? std::atoi(response.c_str() + 9) : 0;
}

inline void expect_error(const httplib::Result& r, int status, const std::string& fragment) {
  ASSERT_TRUE(r) << "no response";
  EXPECT_EQ(r->status, status) << r->body;
  const nlohmann::json body = nlohmann::json::parse(r->body, nullptr, false);
  ASSERT_TRUE(body.is_object() && body.contains("error")) << r->body;
  EXPECT_EQ(body["error"]["code"], status);
  EXPECT_NE(body["error"]["message"].get<std::string>().find(fragment), std::string::npos) << r->body;
}

}  // namespace voxeld::testing
