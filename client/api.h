// The voxeld-client's HTTP side: the API client (errors mapped to exit codes), job following and dataset
// arguments, shared by the subcommands.
#pragma once

#include <httplib.h>

#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

namespace voxeld::client {

using nlohmann::json;

constexpr int kJobNotSucceeded = 1, kUsage = 2, kConnection = 3, kClientSide = 4, kServerSide = 5;

// Raised with the exit code it maps to; main() prints it once.
struct Failure {
  int code;
  std::string message;
};

struct Connection {
  std::string url = "http://127.0.0.1:8080";
  std::string api_key;
  int timeout_s = 300;
};

class Api {
 public:
  explicit Api(const Connection& c) : client_(c.url) {
    if (!client_.is_valid()) throw Failure{kUsage, "--url '" + c.url + "' is not an http://HOST:PORT address"};
    client_.set_connection_timeout(5, 0);
    client_.set_tcp_nodelay(true);
    client_.set_read_timeout(c.timeout_s, 0);
    client_.set_write_timeout(c.timeout_s, 0);
    if (!c.api_key.empty()) client_.set_bearer_token_auth(c.api_key);
    url_ = c.url;
  }

  httplib::Result checked(httplib::Result r, const std::string& what) {
    if (!r) {
      throw Failure{kConnection, what + ": cannot reach " + url_ + " (" + httplib::to_string(r.error()) + ")"};
    }
    if (r->status >= 400) {
      std::string message = r->body;
      try {
        const json body = json::parse(r->body);
        message = body.at("error").at("type").get<std::string>() + ": " + body["error"]["message"].get<std::string>();
      } catch (const std::exception&) {
      }
      throw Failure{r->status >= 500 ? kServerSide : kClientSide,
                    what + ": HTTP " + std::to_string(r->status) + " " + message};
    }
    return r;
  }
  json get_json(const std::string& path) { return json::parse(checked(client_.Get(path), "GET " + path)->body); }
  std::string get_text(const std::string& path) { return checked(client_.Get(path), "GET " + path)->body; }
  json post_json(const std::string& path, const json& body) {
    return json::parse(checked(client_.Post(path, body.dump(), "application/json"), "POST " + path)->body);
  }
  json del(const std::string& path) { return json::parse(checked(client_.Delete(path), "DELETE " + path)->body); }
  httplib::Result post_multipart(const std::string& path, const httplib::MultipartFormDataItems& items) {
    return checked(client_.Post(path, items), "POST " + path);
  }
  // Server-sent events: on_event(name, data) until it returns false or the stream ends.
  void events(const std::string& path, const std::function<bool(const std::string&, const std::string&)>& on_event) {
    std::string buffer;
    bool stop = false;
    auto r = client_.Get(path, [&](const char* data, size_t n) {
      buffer.append(data, n);
      size_t end;
      while ((end = buffer.find("\n\n")) != std::string::npos) {
        const std::string block = buffer.substr(0, end);
        buffer.erase(0, end + 2);
        std::string name = "message", payload;
        size_t start = 0;
        while (start < block.size()) {
          size_t nl = block.find('\n', start);
          if (nl == std::string::npos) nl = block.size();
          const std::string line = block.substr(start, nl - start);
          if (line.rfind("event: ", 0) == 0) name = line.substr(7);
          if (line.rfind("data: ", 0) == 0) payload += line.substr(6);
          start = nl + 1;
        }
        if (!payload.empty() && !on_event(name, payload)) {
          stop = true;
          return false;
        }
      }
      return true;
    });
    if (!stop) checked(std::move(r), "GET " + path);
  }

 private:
  httplib::Client client_;
  std::string url_;
};

std::string read_local(const std::string& path);
void write_local(const std::filesystem::path& path, const std::string& content);
void print_json(const json& j);
// 95 -> "1m35s", 4000 -> "1h06m"
std::string duration(double seconds);
// One progress line of a job on stderr (rewritten in place on a terminal).
void progress_line(const json& job, bool tty);
// Follows a job over its server-sent events until it ends; returns the job as GET /v1/jobs/{id} shows it.
json follow_job(Api& api, long id, bool quiet);
// Follows a job until it stops, prints its outcome; returns 0 when it succeeded.
int wait_job(Api& api, long id, bool quiet);
// ROOT or ROOT:SPLIT, or synthkitti:FRAMES[:SEED]
json dataset(const std::string& spec, const std::string& default_split);
void print_jobs(const json& list);
// What a person reads at a glance: a detection a line (class, score, box, range from the sensor), a model a line.
void print_detections_table(const std::string& file, const json& answer);
void print_models_table(const json& listing);

}  // namespace voxeld::client
