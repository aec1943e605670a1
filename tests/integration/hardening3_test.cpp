// What a third hostile probe of the server found (issue 45), each replayed on the real server over loopback: crafted
// checkpoints (sizes past their records, pairs naming themselves or each other, a record that inflates past its
// limit, a config wider than its weights), a thread limit that hung the server for good, memory that stalled uploads
// could make it hold, header floods, event streams without a cap, request smuggling, a second server on the same
// port, a full state disk, and model names that are path segments or options. Each: a clean 4xx or 503, the server
// alive, /health answering within a second.
#include <gtest/gtest.h>
#include <httplib.h>
#include <sys/resource.h>
#include <unistd.h>

#include <cctype>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <thread>

#include "io/torch_pickle.h"
#include "support/api_expect.h"
#include "support/checkpoint_craft.h"
#include "support/raw_connection.h"
#include "support/server_process.h"
#include "support/test_support.h"

using nlohmann::json;
namespace fs = std::filesystem;

namespace voxeld {
namespace {

using testing::CraftedRecord;
using testing::RawConnection;

const std::string kZoo = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/";
const std::string kModel = kZoo + "cpu_default.ckpt";
const std::string kKey = "hardening-key";
const httplib::Headers kAuth = {{"Authorization", "Bearer " + kKey}};

using testing::message_of;
using testing::status_of;
long rss_kib(pid_t pid) {
  return testing::proc_status_kib(pid, "VmRSS");
}
// /health answers 200 within a second.
bool healthy(int port) {
  httplib::Client c("127.0.0.1", port);
  c.set_connection_timeout(1, 0);
  c.set_read_timeout(1, 0);
  const auto r = c.Get("/health");
  return r && r->status == 200;
}

class Hardening3 : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kModel) || !fs::exists(kZoo + "cpu_real_roi_pair.ckpt"))
      GTEST_SKIP() << "no committed models in " << kZoo;
    fs::create_directories(dir_.file("models"));
    fs::copy_file(kModel, dir_.file("models/cpu_default.ckpt"));
  }
  std::unique_ptr<testing::ServerProcess> serve(const std::vector<std::string>& extra = {},
                                                const std::function<void()>& in_child = nullptr,
                                                long file_size_limit = 0) {
    std::vector<std::string> args = {"--model",           kModel,        "--api-key",       kKey, "--model-dir",
                                     dir_.file("models"), "--state-dir", dir_.file("state")};
    args.insert(args.end(), extra.begin(), extra.end());
    return std::make_unique<testing::ServerProcess>(args, true, "", file_size_limit, "", in_child);
  }
  // The hostile checkpoints of the probe, in the model directory by name.
  void craft_checkpoints() {
    const CheckpointArchive a = verify_checkpoint_archive(kModel);
    const uint32_t n = static_cast<uint32_t>(a.find("voxeld_notes")->numel());
    std::vector<CraftedRecord> records = testing::read_records(kModel);
    const std::string pickle = testing::record_named(records, "/data.pkl").bytes;
    auto write = [&](const std::string& name, const std::function<void(std::vector<CraftedRecord>&)>& change) {
      std::vector<CraftedRecord> copy = records;
      change(copy);
      testing::write_zip(dir_.file("models/" + name), copy);
    };
    write("huge_notes.ckpt", [&](auto& r) {
      testing::record_named(r, "/data.pkl").bytes = testing::with_declared_int(pickle, "voxeld_notes", n, 200000000, 1);
    });
    write("over_notes.ckpt", [&](auto& r) {
      testing::record_named(r, "/data.pkl").bytes = testing::with_declared_int(pickle, "voxeld_notes", n, n + 4096, 1);
    });
    write("bomb.ckpt", [&](auto& r) {
      CraftedRecord& code = testing::record_named(r, "/code/__torch__.py");
      code.bytes = std::string(64u << 20, ' ');
      code.deflate = true;
    });
    // A config asking for a far wider RPN than the weights it holds: every digit of rpn_layers and rpn_filters a 9.
    std::string config;
    ASSERT_TRUE(a.byte_tensor("voxeld_config", &config));
    for (const char* key : {"rpn_layers = ", "rpn_filters = "}) {
      const size_t at = config.find(key);
      ASSERT_NE(at, std::string::npos);
      for (size_t i = at + std::strlen(key); i < config.size() && config[i] != '\n'; ++i)
        if (std::isdigit(static_cast<unsigned char>(config[i]))) config[i] = '9';
    }
    write("wide_rpn.ckpt", [&](auto& r) {
      testing::record_named(r, "/data/" + a.find("voxeld_config")->storage_key)
          .bytes.replace(a.find("voxeld_config")->offset, config.size(), config);
    });
    // Pairs by reference: one naming itself, two naming each other (names of cpu_real_roi.ckpt's 17 characters).
    const CheckpointArchive pair = verify_checkpoint_archive(kZoo + "cpu_real_roi_pair.ckpt");
    const std::string file_key = pair.find("member.0.file")->storage_key;
    const std::vector<CraftedRecord> pair_records = testing::read_records(kZoo + "cpu_real_roi_pair.ckpt");
    for (const auto& [name, first] :
         std::vector<std::pair<std::string, std::string>>{{"selfref_pair.ckpt", "selfref_pair.ckpt"},
                                                          {"pair_a_refer.ckpt", "pair_b_refer.ckpt"},
                                                          {"pair_b_refer.ckpt", "pair_a_refer.ckpt"}}) {
      std::vector<CraftedRecord> copy = pair_records;
      testing::record_named(copy, "/data/" + file_key).bytes = first;
      testing::write_zip(dir_.file("models/" + name), copy);
    }
  }
  testing::TempDir dir_;
};

// 1, 2 and the checkpoint parts of 4: each crafted file is a 422 naming what is wrong, the server lives, and its
// memory stays where it was; a model directory holding them all still starts and serves the good model.
TEST_F(Hardening3, CraftedCheckpointsAreRefusedAndTheServerLives) {
  craft_checkpoints();
  auto server = serve();
  httplib::Client c = server->client();
  const long rss_before = rss_kib(server->pid());
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"huge_notes.ckpt", "reaches element 199999999"},
      {"over_notes.ckpt", "reaches element"},
      {"bomb.ckpt", "a compressed record of a checkpoint may hold"},
      {"wide_rpn.ckpt", "its config needs at least"},
      {"selfref_pair.ckpt", "is itself an ensemble"},
      {"pair_a_refer.ckpt", "is itself an ensemble"}};
  for (const auto& [name, why] : cases) {
    const auto start = std::chrono::steady_clock::now();
    const auto r =
        c.Post("/v1/models/load", kAuth, json({{"name", name}, {"model", "crafted"}}).dump(), "application/json");
    testing::expect_error(r, 422, why);
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 10) << name;
    EXPECT_TRUE(healthy(server->port())) << name;
  }
  // GET /v1/models (public) lists what is served, no heap.
  const auto models = c.Get("/v1/models");
  ASSERT_TRUE(models && models->status == 200);
  EXPECT_EQ(json::parse(models->body)["models"].size(), 1u);
  EXPECT_LT(rss_kib(server->pid()) - rss_before, 100 * 1024);
  server.reset();
  // Served from the directory alone: the crafted files are left out (each with its reason), the good one served.
  auto from_dir = std::make_unique<testing::ServerProcess>(
      std::vector<std::string>{"--model-dir", dir_.file("models"), "--state-dir", dir_.file("state2")}, true, "", 0,
      dir_.file("serve.err"));
  httplib::Client d = from_dir->client();
  const auto ready = d.Get("/ready");
  ASSERT_TRUE(ready && ready->status == 200);
  EXPECT_EQ(json::parse(ready->body)["models"], json::array({"cpu_default"}));
  from_dir.reset();
  const std::string err = text::read_file(dir_.file("serve.err"));
  EXPECT_NE(err.find("cannot load model huge_notes"), std::string::npos) << err;
  EXPECT_NE(err.find("cannot load model selfref_pair"), std::string::npos) << err;
}

// 7: two Content-Length (or Transfer-Encoding) headers are a 400 and a close; the request hidden in the body is
// never run.
TEST_F(Hardening3, TwoFramingHeadersAreRefusedAndTheHiddenRequestNeverRuns) {
  auto server = serve();
  const std::string hidden = "DELETE /v1/models/cpu_default HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer " + kKey +
                             "\r\nContent-Length: 0\r\n\r\n";
  for (const std::string& framing :
       std::vector<std::string>{"Content-Length: 0\r\nContent-Length: " + std::to_string(hidden.size()) + "\r\n",
                                "Transfer-Encoding: chunked\r\nTransfer-Encoding: chunked\r\n"}) {
    RawConnection raw(server->port());
    ASSERT_TRUE(raw.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\n" + framing + "\r\n" + hidden));
    const std::string said = raw.read_response(5);
    EXPECT_EQ(status_of(said), 400) << said;
    EXPECT_NE(said.find("two '"), std::string::npos) << said;
    EXPECT_TRUE(raw.closed_within(5));
  }
  httplib::Client c = server->client();
  const auto models = c.Get("/v1/models");
  ASSERT_TRUE(models && models->status == 200);
  EXPECT_EQ(json::parse(models->body)["models"].size(), 1u) << "the hidden DELETE ran";
}

// A body of n random points in front of the car, as a KITTI .bin.
std::string random_cloud(size_t n) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> x(2, 60), y(-20, 20), z(-2, 1);
  std::vector<float> v;
  for (size_t i = 0; i < n; ++i) v.insert(v.end(), {x(rng), y(rng), z(rng), 0.5f});
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float));
}
// The (status, body) of each Content-Length response in `said`, in order.
std::vector<std::pair<int, std::string>> responses_in(const std::string& said) {
  std::vector<std::pair<int, std::string>> out;
  for (size_t at = 0; at < said.size();) {
    const size_t head = said.find("\r\n\r\n", at);
    if (head == std::string::npos) break;
    const std::string headers = said.substr(at, head - at);
    const size_t length_at = headers.find("Content-Length: ");
    const size_t length = length_at == std::string::npos ? 0 : std::stoul(headers.substr(length_at + 16));
    out.emplace_back(status_of(headers), said.substr(head + 4, length));
    at = head + 4 + length;
  }
  return out;
}

// 10 (pipelining): requests sent back to back in one TCP segment, bodies and a chunked one among them, are each
// answered, in order (httplib's own stream dropped what it had read ahead with the connection).
TEST_F(Hardening3, PipelinedRequestsInOneSegmentAreAnsweredInOrder) {
  auto server = serve();
  const std::string cloud = random_cloud(2000);
  const auto hex = [](size_t n) {
    std::ostringstream out;
    out << std::hex << n;
    return out.str();
  };
  // Three chunks, one of them a byte with an extension, and the last chunk.
  const std::string chunked_body = "7d0\r\n" + cloud.substr(0, 2000) + "\r\n1;ext=1\r\n" + cloud.substr(2000, 1) +
                                   "\r\n" + hex(cloud.size() - 2001) + "\r\n" + cloud.substr(2001) + "\r\n0\r\n\r\n";
  const std::string all =
      "GET /health HTTP/1.1\r\nHost: x\r\n\r\n"
      "POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\nContent-Length: " +
      std::to_string(cloud.size()) + "\r\n\r\n" + cloud +
      "POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\nTransfer-Encoding: "
      "chunked\r\n\r\n" +
      chunked_body + "GET /v1/models HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n";
  RawConnection raw(server->port());
  ASSERT_TRUE(raw.send_text(all));
  std::string said;
  EXPECT_TRUE(raw.closed_within(30, &said));
  const auto answers = responses_in(said);
  ASSERT_EQ(answers.size(), 4u) << said.substr(0, 2000);
  for (const auto& [status, body] : answers) EXPECT_EQ(status, 200) << body;
  EXPECT_EQ(json::parse(answers[0].second)["status"], "ok") << answers[0].second;
  EXPECT_TRUE(json::parse(answers[1].second).contains("detections")) << answers[1].second;
  // The chunked cloud is the same cloud: the same answer.
  EXPECT_EQ(json::parse(answers[2].second)["detections"], json::parse(answers[1].second)["detections"]);
  EXPECT_TRUE(json::parse(answers[3].second).contains("models")) << answers[3].second;
}

// What follows a request httplib could not parse (a 414, a 400 for its request line) is not taken for requests of
// its own: the answer, then the connection closes. A "100 Continue" before a parsed request is no such answer.
TEST_F(Hardening3, AnUnparsedRequestClosesItsConnectionAfterTheAnswer) {
  auto server = serve();
  {
    RawConnection raw(server->port());
    ASSERT_TRUE(raw.send_text("GET /health?x=" + std::string(9000, 'a') + " HTTP/1.1\r\nHost: x\r\n\r\n" +
                              "GET /health HTTP/1.1\r\nHost: x\r\n\r\n"));
    std::string said;
    EXPECT_TRUE(raw.closed_within(5, &said));
    const auto answers = responses_in(said);
    ASSERT_EQ(answers.size(), 1u) << said.substr(0, 500);
    EXPECT_EQ(answers[0].first, 414);
  }
  {
    RawConnection raw(server->port());
    const std::string cloud = random_cloud(100);
    ASSERT_TRUE(
        raw.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                      "Expect: 100-continue\r\nContent-Length: " +
                      std::to_string(cloud.size()) + "\r\n\r\n" + cloud +
                      "GET /health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"));
    std::string said;
    EXPECT_TRUE(raw.closed_within(30, &said));
    EXPECT_NE(said.find("HTTP/1.1 100 Continue"), std::string::npos) << said.substr(0, 300);
    const size_t after = said.find("\r\n\r\n") + 4;  // past the 100 Continue
    const auto answers = responses_in(said.substr(after));
    ASSERT_EQ(answers.size(), 2u) << said.substr(0, 500);
    EXPECT_EQ(answers[0].first, 200);
    EXPECT_EQ(answers[1].first, 200) << "the connection stayed open for the next request";
  }
  EXPECT_TRUE(healthy(server->port()));
}

// 10 (chunk sizes): a chunk line that is not 1-16 hex digits and CRLF, or data not followed by CRLF, is a 400
// naming it at once, and the connection is closed (httplib read "-10" as a size near 2^64 and waited for the
// body-rate deadline).
TEST_F(Hardening3, MalformedChunksAreRefusedAtOnce) {
  auto server = serve();
  for (const auto& [bad, says] :
       std::vector<std::pair<std::string, std::string>>{{"-10\r\n", "start with a hex digit, not '-'"},
                                                        {"0x10\r\n", "holds 'x'"},
                                                        {"10\nabcd", "bare LF"},
                                                        {"4\r\nabcdefgh", "followed by CRLF"},
                                                        {"11111111111111111\r\n", "more than 16 hex digits"}}) {
    RawConnection raw(server->port());
    const auto start = std::chrono::steady_clock::now();
    ASSERT_TRUE(
        raw.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                      "Transfer-Encoding: chunked\r\n\r\n" +
                      bad));
    const std::string said = raw.read_response(5);
    EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 1.0) << bad;
    const auto answers = responses_in(said);
    ASSERT_EQ(answers.size(), 1u) << said;
    EXPECT_EQ(answers[0].first, 400) << said;
    const std::string message = json::parse(answers[0].second)["error"]["message"];
    EXPECT_NE(message.find("malformed chunked body"), std::string::npos) << message;
    EXPECT_NE(message.find(says), std::string::npos) << message;
    EXPECT_TRUE(raw.closed_within(3)) << bad;
  }
  EXPECT_TRUE(healthy(server->port()));
}

// 4 (headers): more than 100 headers, or more than --max-header-kb, is a 431; a flood of headers is cut at once,
// and the memory it took is given back.
TEST_F(Hardening3, HeaderFloodsAreCutWith431) {
  auto server = serve();
  std::string many = "GET /health HTTP/1.1\r\nHost: x\r\n";
  for (int i = 0; i < 150; ++i) many += "X-H" + std::to_string(i) + ": y\r\n";
  RawConnection a(server->port());
  ASSERT_TRUE(a.send_text(many + "\r\n"));
  const std::string said = a.read_response(5);
  EXPECT_EQ(status_of(said), 431) << said;
  EXPECT_NE(said.find("headers_too_large"), std::string::npos) << said;
  const long rss_before = rss_kib(server->pid());
  // 64 MB of headers as fast as loopback takes them: the connection is cut within a second or two, long before
  // the header deadline, having sent a small part of it.
  std::string flood = "GET /health HTTP/1.1\r\nHost: x\r\n";
  const std::string line = "X-Flood: " + std::string(8000, 'a') + "\r\n";
  while (flood.size() < (64u << 20)) flood += line;
  RawConnection b(server->port());
  const auto start = std::chrono::steady_clock::now();
  const size_t sent = b.send_within(flood, 8);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5);
  EXPECT_LT(sent, flood.size());
  EXPECT_TRUE(b.closed_within(3));
  EXPECT_TRUE(healthy(server->port()));
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_LT(rss_kib(server->pid()) - rss_before, 100 * 1024);
}

// 9: a second server on the same port fails to start instead of sharing its requests.
TEST_F(Hardening3, ASecondServerOnThePortFailsToStart) {
  auto server = serve();
  const auto second = testing::run_command(
      "timeout 30 " + std::string(VOXELD_BINARY),
      "serve --port " + std::to_string(server->port()) + " --model " + kModel + " --state-dir " + dir_.file("state2"));
  EXPECT_NE(second.exit_code, 0) << second.output;
  EXPECT_NE(second.exit_code, 124) << "the second server kept running";
  EXPECT_NE(second.output.find("cannot listen on 127.0.0.1:" + std::to_string(server->port())), std::string::npos)
      << second.output;
  EXPECT_TRUE(healthy(server->port()));
}

// 10: names that are path segments or options, an empty name, and one model more than --max-models.
TEST_F(Hardening3, ModelNamesAndTheModelCap) {
  auto server = serve({"--max-models", "2"});
  httplib::Client c = server->client();
  for (const std::string name : {".", "..", "-rf", ""}) {
    const auto r = c.Post("/v1/models/load", kAuth, json({{"name", "cpu_default.ckpt"}, {"model", name}}).dump(),
                          "application/json");
    ASSERT_TRUE(r);
    EXPECT_EQ(r->status, 400) << "'" << name << "': " << r->body;
  }
  const auto second = c.Post("/v1/models/load", kAuth, json({{"name", "cpu_default.ckpt"}, {"model", "second"}}).dump(),
                             "application/json");
  ASSERT_TRUE(second);
  EXPECT_EQ(second->status, 200) << second->body;
  const auto third = c.Post("/v1/models/load", kAuth, json({{"name", "cpu_default.ckpt"}, {"model", "third"}}).dump(),
                            "application/json");
  ASSERT_TRUE(third);
  EXPECT_EQ(third->status, 409) << third->body;
  EXPECT_NE(message_of(third).find("--max-models 2"), std::string::npos) << third->body;
  // Replacing a served name is no new model.
  const auto again = c.Post("/v1/models/load", kAuth, json({{"name", "cpu_default.ckpt"}, {"model", "second"}}).dump(),
                            "application/json");
  ASSERT_TRUE(again);
  EXPECT_EQ(again->status, 200) << again->body;
}

// 4 (bodies): uploads that stall short of their end hold their reservation of the memory budget, and the ones past
// it are refused with a 503 before any of their body is read; once they end, the memory is back.
TEST_F(Hardening3, StalledUploadsAreBoundedByTheMemoryBudget) {
  auto server = serve({"--memory-budget-mb", "300"});
  const long rss_before = rss_kib(server->pid());
  const size_t length = 60u << 20;
  std::vector<std::unique_ptr<RawConnection>> uploads;
  int refused = 0, held = 0;
  for (int i = 0; i < 8; ++i) {
    uploads.push_back(std::make_unique<RawConnection>(server->port()));
    RawConnection& u = *uploads.back();
    ASSERT_TRUE(
        u.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                    "Content-Length: " +
                    std::to_string(length) + "\r\n\r\n"));
    u.send_within(std::string(length - 16, '\0'), 10);  // all but its last 16 bytes
    const std::string said = u.read_response(0.5);
    if (status_of(said) == 503) {
      ++refused;
      EXPECT_NE(said.find("Retry-After"), std::string::npos) << said.substr(0, 400);
      EXPECT_NE(said.find("memory budget"), std::string::npos) << said.substr(0, 400);
    } else {
      ++held;
    }
  }
  // 300 MiB holds two bodies of 60 MB reserved twice over (the body and the cloud parsed from it).
  EXPECT_EQ(held, 2);
  EXPECT_EQ(refused, 6);
  EXPECT_TRUE(healthy(server->port()));
  uploads.clear();
  std::this_thread::sleep_for(std::chrono::seconds(1));
  EXPECT_LT(rss_kib(server->pid()) - rss_before, 100 * 1024);
  httplib::Client c = server->client();
  const auto metrics = c.Get("/metrics");
  ASSERT_TRUE(metrics && metrics->status == 200);
  EXPECT_NE(metrics->body.find("voxeld_memory_reserved_bytes 0\n"), std::string::npos);
}

// 5: event streams beyond --max-event-streams are a 503; the others stay open and /health answers.
TEST_F(Hardening3, EventStreamsAreCapped) {
  auto server = serve({"--max-event-streams", "2", "--max-jobs", "1"});
  httplib::Client c = server->client();
  // A job that stays queued behind a running one keeps its stream open.
  std::vector<long> ids;
  for (int i = 0; i < 2; ++i) {
    const auto r = c.Post("/v1/jobs", kAuth,
                          json({{"kind", "train"},
                                {"config", "cpu_default"},
                                {"data", json::array({{{"synthkitti", {{"frames", 4}, {"seed", 1}}}}})},
                                {"epochs", 50}})
                              .dump(),
                          "application/json");
    ASSERT_TRUE(r);
    ASSERT_EQ(r->status, 201) << r->body;
    ids.push_back(json::parse(r->body)["id"].get<long>());
  }
  const std::string events = "GET /v1/jobs/" + std::to_string(ids[1]) + "/events HTTP/1.1\r\nHost: x\r\n\r\n";
  std::vector<std::unique_ptr<RawConnection>> streams;
  for (int i = 0; i < 2; ++i) {
    streams.push_back(std::make_unique<RawConnection>(server->port()));
    ASSERT_TRUE(streams.back()->send_text(events));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  for (auto& s : streams) EXPECT_NE(s->read_available().find("200 OK"), std::string::npos);
  RawConnection third(server->port());
  ASSERT_TRUE(third.send_text(events));
  const std::string said = third.read_response(5);
  EXPECT_EQ(status_of(said), 503) << said;
  EXPECT_NE(said.find("--max-event-streams"), std::string::npos) << said;
  EXPECT_TRUE(healthy(server->port()));
  // A stream that ends gives its place back.
  streams.pop_back();
  bool reopened = false;
  for (int attempt = 0; attempt < 20 && !reopened; ++attempt) {
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    RawConnection again(server->port());
    again.send_text(events);
    reopened = status_of(again.read_response(1)) == 200;
  }
  EXPECT_TRUE(reopened);
  for (long id : ids) c.Delete("/v1/jobs/" + std::to_string(id), kAuth);
}

// 8: on a state disk where nothing can be written the server still starts and detects; jobs answer 503 and /ready
// says why.
TEST_F(Hardening3, AFullStateDiskLeavesDetectionUp) {
  auto server = serve({}, nullptr, 1);  // RLIMIT_FSIZE 1 byte: every write past it fails as on a full disk
  httplib::Client c = server->client();
  const auto ready = c.Get("/ready");
  ASSERT_TRUE(ready && ready->status == 200);
  EXPECT_EQ(json::parse(ready->body)["jobs"].get<std::string>().rfind("unavailable: ", 0), 0u) << ready->body;
  const auto jobs = c.Get("/v1/jobs", kAuth);
  ASSERT_TRUE(jobs);
  EXPECT_EQ(jobs->status, 503) << jobs->body;
  EXPECT_NE(message_of(jobs).find("jobs are unavailable"), std::string::npos);
  std::string cloud(16 * 1000, '\0');
  for (int i = 0; i < 1000; ++i) {
    const float p[4] = {10.0f + static_cast<float>(i % 20), -5.0f + static_cast<float>(i % 10), -1.0f, 0.5f};
    std::memcpy(cloud.data() + 16 * i, p, 16);
  }
  const auto detect = c.Post("/v1/detect", cloud, "application/octet-stream");
  ASSERT_TRUE(detect);
  EXPECT_EQ(detect->status, 200) << detect->body;
}

// 3: under a thread limit (RLIMIT_NPROC, as an unprivileged user: root is exempt) idle connections past it are
// refused with a 503 instead of hanging the server for good; once they go, it answers again, and SIGTERM stops it.
TEST_F(Hardening3, AThreadLimitRefusesConnectionsAndNeverHangs) {
  if (geteuid() != 0) GTEST_SKIP() << "needs root to run the server as an unprivileged user under a thread limit";
  fs::permissions(dir_.path(), fs::perms::all, fs::perm_options::add);
  fs::create_directories(dir_.file("state"));
  fs::permissions(dir_.file("state"), fs::perms::all, fs::perm_options::add);
  const uid_t nobody = 65534;
  auto server = serve({"--header-timeout", "3"}, [nobody] {
    if (setgid(nobody) != 0 || setuid(nobody) != 0) _exit(125);
    rlimit limit{64, 64};
    if (setrlimit(RLIMIT_NPROC, &limit) != 0) _exit(125);
  });
  std::vector<std::unique_ptr<RawConnection>> idle;
  for (int i = 0; i < 100; ++i) {
    idle.push_back(std::make_unique<RawConnection>(server->port()));
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  // Some of them were told 503 at once: the thread limit was reached.
  int refused = 0;
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  for (auto& c : idle) refused += status_of(c->read_available()) == 503;
  EXPECT_GT(refused, 0);
  idle.clear();
  bool answered = false;
  for (int attempt = 0; attempt < 20 && !answered; ++attempt) {
    answered = healthy(server->port());
    if (!answered) std::this_thread::sleep_for(std::chrono::milliseconds(500));
  }
  EXPECT_TRUE(answered) << "the server did not recover";
  const auto start = std::chrono::steady_clock::now();
  const int status = server->stop_and_wait();
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 10);
  EXPECT_TRUE(WIFEXITED(status) || WIFSIGNALED(status));
}

// 6: a fov=full request counts as 4 detections in the queue and the test-time flip as 2, so 16 of them can no longer
// hold a front request for a minute: with the worker busy and --queue 4, one fov=full request fills the queue.
TEST_F(Hardening3, FullFieldOfViewAndTheFlipCountAsSeveralDetectionsInTheQueue) {
  auto server = serve({"--queue", "4"});
  std::string big(16u * 1000000, '\0');  // a million points over the whole range: seconds of work all around
  std::mt19937 rng(45);
  std::uniform_real_distribution<float> x(-70, 70), y(-40, 40), z(-3, 1);
  for (size_t i = 0; i < 1000000; ++i) {
    const float p[4] = {x(rng), y(rng), z(rng), 0.5f};
    std::memcpy(big.data() + 16 * i, p, 16);
  }
  std::thread busy([&] {
    httplib::Client c = server->client();
    const auto r = c.Post("/v1/detect?fov=full&test_time_flip=true", big, "application/octet-stream");
    EXPECT_TRUE(r && r->status == 200) << (r ? r->body.substr(0, 300) : "no answer");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));  // the worker has taken it
  const std::string small = big.substr(0, 16 * 1000);
  std::thread queued([&] {
    httplib::Client c = server->client();
    const auto r = c.Post("/v1/detect?fov=full", small, "application/octet-stream");
    EXPECT_TRUE(r && r->status == 200) << (r ? r->body.substr(0, 300) : "no answer");
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  httplib::Client c = server->client();
  const auto front = c.Post("/v1/detect", small, "application/octet-stream");
  ASSERT_TRUE(front);
  EXPECT_EQ(front->status, 503) << front->body;
  EXPECT_NE(message_of(front).find("4 of 4 detections waiting; this request counts as 1"), std::string::npos)
      << front->body;
  EXPECT_TRUE(healthy(server->port()));
  busy.join();
  queued.join();
  // The queue empty again: a front request is answered.
  const auto after = c.Post("/v1/detect", small, "application/octet-stream");
  ASSERT_TRUE(after);
  EXPECT_EQ(after->status, 200) << after->body;
}

// 4 (lists and disk): an eval job naming a million classes is a 400 at once (it cost 17.5 s and made every GET
// /v1/jobs 21 MB), and a train job whose SynthKITTI sets would not fit the state disk is a 507 at submit.
TEST_F(Hardening3, JobListsAreBoundedAndTheirDiskIsCheckedAtSubmit) {
  auto server = serve();
  httplib::Client c = server->client();
  json classes = json::array();
  for (int i = 0; i < 1000000; ++i) classes.push_back("Car");
  const auto start = std::chrono::steady_clock::now();
  const auto eval = c.Post(
      "/v1/jobs", kAuth,
      json({{"kind", "eval"}, {"data", {{"synthkitti", {{"frames", 4}, {"seed", 1}}}}}, {"classes", classes}}).dump(),
      "application/json");
  ASSERT_TRUE(eval);
  EXPECT_EQ(eval->status, 400) << eval->body.substr(0, 300);
  EXPECT_NE(message_of(eval).find("classes lists 1000000 names; at most 8"), std::string::npos);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 10);
  // 64 SynthKITTI sets of 20,000 frames: about 2.5 TB.
  json data = json::array();
  for (int seed = 0; seed < 64; ++seed) data.push_back({{"synthkitti", {{"frames", 20000}, {"seed", seed}}}});
  const auto train =
      c.Post("/v1/jobs", kAuth, json({{"kind", "train"}, {"config", "cpu_default"}, {"data", data}}).dump(),
             "application/json");
  ASSERT_TRUE(train);
  EXPECT_EQ(train->status, 507) << train->body.substr(0, 300);
  EXPECT_NE(message_of(train).find("the job would write about"), std::string::npos) << train->body;
  data.push_back(data[0]);
  const auto long_list =
      c.Post("/v1/jobs", kAuth, json({{"kind", "train"}, {"config", "cpu_default"}, {"data", data}}).dump(),
             "application/json");
  ASSERT_TRUE(long_list);
  EXPECT_EQ(long_list->status, 400) << long_list->body.substr(0, 300);
  EXPECT_NE(message_of(long_list).find("data lists 65 datasets; at most 64"), std::string::npos);
  const auto jobs = c.Get("/v1/jobs", kAuth);
  ASSERT_TRUE(jobs && jobs->status == 200);
  EXPECT_TRUE(json::parse(jobs->body)["jobs"].empty()) << "a refused job was stored";
}

// 4 (images): a camera picture is reserved from its header (16 bytes a pixel) before it is decoded: 4096 x 4096
// is 256 MiB, past a 200 MiB budget: a 503; a KITTI-sized picture draws.
TEST_F(Hardening3, CameraPicturesAreReservedBeforeTheyAreDecoded) {
  const auto sim =
      testing::run_command(VOXELD_BINARY, "simulate --out " + dir_.file("synth") + " --frames 1 --seed 45");
  ASSERT_EQ(sim.exit_code, 0) << sim.output;
  auto server = serve({"--memory-budget-mb", "200"});
  httplib::Client c = server->client();
  const std::string frame = dir_.file("synth/training/");
  const auto post = [&](const std::string& image) {
    const httplib::MultipartFormDataItems parts = {
        {"cloud", text::read_file(frame + "velodyne/000000.bin"), "000000.bin", "application/octet-stream"},
        {"calib", text::read_file(frame + "calib/000000.txt"), "000000.txt", "text/plain"},
        {"image", image, "000000.png", "image/png"}};
    return c.Post("/v1/detect?format=png&view=camera", parts);
  };
  // A PNG's signature and IHDR (4096 x 4096, 8-bit RGB): all the reservation reads.
  std::string ihdr = "IHDR";
  for (const uint32_t v : {4096u, 4096u}) ihdr += std::string{char(v >> 24), char(v >> 16), char(v >> 8), char(v)};
  ihdr += std::string("\x08\x02\x00\x00\x00", 5);
  const uint32_t crc = static_cast<uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(ihdr.data()), 17));
  const std::string big = std::string("\x89PNG\r\n\x1a\n", 8) + std::string("\x00\x00\x00\x0d", 4) + ihdr +
                          std::string{char(crc >> 24), char(crc >> 16), char(crc >> 8), char(crc)};
  const auto refused = post(big);
  ASSERT_TRUE(refused);
  EXPECT_EQ(refused->status, 503) << refused->body.substr(0, 300);
  EXPECT_NE(message_of(refused).find("a camera picture of 4096 x 4096 needs 256 MiB"), std::string::npos)
      << refused->body;
  EXPECT_FALSE(refused->get_header_value("Retry-After").empty());
  const auto drawn = post(text::read_file(frame + "image_2/000000.png"));
  ASSERT_TRUE(drawn);
  EXPECT_EQ(drawn->status, 200) << drawn->body.substr(0, 300);
  EXPECT_EQ(drawn->get_header_value("Content-Type"), "image/png");
}

// 10 (memory pressure): under an address-space limit a body the server cannot hold is a 503 with Retry-After (it
// was a 500 std::bad_alloc), and the server goes on answering and detecting.
TEST_F(Hardening3, UnderAMemoryLimitABodyTooBigToHoldIs503) {
  long peak = 0;
  {
    auto probe = serve();
    peak = testing::proc_status_kib(probe->pid(), "VmPeak");
  }
  ASSERT_GT(peak, 0);
  // Room for the server as it starts and answers, not for a 768 MB body (its string grows to 1 GiB).
  const rlim_t limit = static_cast<rlim_t>(peak + 400 * 1024) * 1024;
  auto server = serve({"--max-body-mb", "1024", "--memory-budget-mb", "8192"}, [limit] {
    rlimit l{limit, limit};
    if (setrlimit(RLIMIT_AS, &l) != 0) _exit(125);
  });
  const size_t length = 768u << 20;
  RawConnection upload(server->port());
  ASSERT_TRUE(
      upload.send_text("POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                       "Content-Length: " +
                       std::to_string(length) + "\r\n\r\n"));
  const std::string zeros(16u << 20, '\0');
  for (size_t sent = 0; sent < length;) {
    const size_t n = upload.send_within(zeros.substr(0, std::min(zeros.size(), length - sent)), 5);
    if (n == 0) break;
    sent += n;
  }
  const std::string said = upload.read_response(10);
  EXPECT_EQ(status_of(said), 503) << said.substr(0, 400);
  EXPECT_NE(said.find("Retry-After"), std::string::npos) << said.substr(0, 400);
  EXPECT_NE(said.find("out of memory"), std::string::npos) << said.substr(0, 400);
  bool answered = false;
  for (int attempt = 0; attempt < 10 && !answered; ++attempt) {
    answered = healthy(server->port());
    if (!answered) std::this_thread::sleep_for(std::chrono::milliseconds(300));
  }
  EXPECT_TRUE(answered);
  std::string cloud(16 * 1000, '\0');
  for (int i = 0; i < 1000; ++i) {
    const float p[4] = {10.0f + static_cast<float>(i % 20), -5.0f + static_cast<float>(i % 10), -1.0f, 0.5f};
    std::memcpy(cloud.data() + 16 * i, p, 16);
  }
  httplib::Client c = server->client();
  const auto detect = c.Post("/v1/detect", cloud, "application/octet-stream");
  ASSERT_TRUE(detect);
  EXPECT_EQ(detect->status, 200) << detect->body;
}

}  // namespace
}  // namespace voxeld
