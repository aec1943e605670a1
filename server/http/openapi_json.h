// The contract as JSON (GET /openapi.json, read by the docs page): openapi/openapi.yaml converted with yaml-cpp.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

namespace voxeld::http {

// Plain scalars become booleans, nulls and numbers as YAML 1.2's core schema reads them; quoted ones stay strings.
nlohmann::json openapi_json(const std::string& yaml);

}  // namespace voxeld::http
