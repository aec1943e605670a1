#include "http/openapi_json.h"

#include <yaml-cpp/yaml.h>

#include <regex>

#include <stdexcept>

namespace voxeld::http {

namespace {

nlohmann::json scalar(const YAML::Node& node) {
  const std::string& v = node.Scalar();
  if (node.Tag() == "!") return v;  // quoted
  static const std::regex integer("[-+]?[0-9]+");
  static const std::regex real("[-+]?(\\.[0-9]+|[0-9]+(\\.[0-9]*)?)([eE][-+]?[0-9]+)?");
  if (v == "true" || v == "True" || v == "TRUE") return true;
  if (v == "false" || v == "False" || v == "FALSE") return false;
  if (v == "null" || v == "Null" || v == "NULL" || v == "~" || v.empty()) return nullptr;
  if (std::regex_match(v, integer)) return std::stoll(v);
  if (std::regex_match(v, real)) return std::stod(v);
  return v;
}

nlohmann::json convert(const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Map: {
      nlohmann::json out = nlohmann::json::object();
      for (const auto& kv : node) out[kv.first.as<std::string>()] = convert(kv.second);
      return out;
    }
    case YAML::NodeType::Sequence: {
      nlohmann::json out = nlohmann::json::array();
      for (const auto& item : node) out.push_back(convert(item));
      return out;
    }
    case YAML::NodeType::Scalar: return scalar(node);
    default: return nullptr;
  }
}

}  // namespace

nlohmann::json openapi_json(const std::string& yaml) {
  // Parsed once: the embedded contract does not change while the server runs.
  static const nlohmann::json cached = [&] {
    try {
      return convert(YAML::Load(yaml));
    } catch (const YAML::Exception& e) {
      throw std::runtime_error(std::string("openapi.yaml does not parse: ") + e.what());
    }
  }();
  return cached;
}

}  // namespace voxeld::http
