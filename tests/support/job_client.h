// The job API from a test's side: submit a job, read it, and poll it until a condition holds.
#pragma once

#include <gtest/gtest.h>
#include <httplib.h>

#include <chrono>
#include <functional>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <thread>

namespace voxeld::testing {

inline nlohmann::json submit_job(httplib::Client& c, const httplib::Headers& auth, const nlohmann::json& request) {
  auto r = c.Post("/v1/jobs", auth, request.dump(), "application/json");
  if (!r || r->status != 201) throw std::runtime_error("submit failed: " + (r ? r->body : std::string("no answer")));
  return nlohmann::json::parse(r->body);
}

inline nlohmann::json get_job(httplib::Client& c, long id) {
  auto r = c.Get("/v1/jobs/" + std::to_string(id));
  if (!r || r->status != 200) throw std::runtime_error("GET job failed" + (r ? ": " + r->body : std::string()));
  return nlohmann::json::parse(r->body);
}

// Polls the job until pred holds or the time runs out; returns the last view.
inline nlohmann::json wait_for(httplib::Client& c, long id, const std::function<bool(const nlohmann::json&)>& pred,
                               double seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  nlohmann::json j;
  while (std::chrono::steady_clock::now() < end) {
    j = get_job(c, id);
    if (pred(j)) return j;
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  ADD_FAILURE() << "timed out waiting on job " << id << ": " << j.dump();
  return j;
}

}  // namespace voxeld::testing
