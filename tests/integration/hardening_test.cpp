// What a second hostile probe of the server found (issue 29), each on the real server over loopback: a JSON body
// nested 100,000 deep (a stack overflow), chunked bodies without a deadline or a size limit, a deadline that grew
// with the claimed Content-Length, a PNG decompression bomb, the busy answer's length, an unbounded job queue, a
// 500 with the server's path in it, and the smaller ones (NUL bytes in headers and paths, the Bearer scheme's case,
// empty clouds by path, 414, option-like names, damaged checkpoints at submit, an emptied database). Then a property
// test of chunked bodies: random chunkings of a cloud arrive whole, and past the limit are refused as they arrive.
#include <gtest/gtest.h>
#include <httplib.h>
#include <zlib.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <thread>

#include "common/text.h"
#include "support/api_expect.h"
#include "support/raw_connection.h"
#include "support/server_process.h"
#include "support/test_support.h"

using nlohmann::json;
namespace fs = std::filesystem;

namespace voxeld {
namespace {

using testing::RawConnection;

const std::string kModel = std::string(VOXELD_SOURCE_DIR) + "/model/zoo/cpu_default.ckpt";
const std::string kKey = "hardening-key";

// A data root with one simulated KITTI frame (cloud, calibration, camera image) and an empty cloud, and a model
// directory with the committed model.
class Hardening : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kModel)) GTEST_SKIP() << "no model at " << kModel;
    const auto sim =
        testing::run_command(VOXELD_BINARY, "simulate --out " + dir_.file("data/synth") + " --frames 1 --seed 29");
    ASSERT_EQ(sim.exit_code, 0) << sim.output;
    std::ofstream(dir_.file("data/empty.bin"), std::ios::binary).flush();
    fs::create_directories(dir_.file("models"));
    fs::copy_file(kModel, dir_.file("models/cpu_default.ckpt"));
  }
  std::string frame(const std::string& kind, const std::string& ext) const {
    return dir_.file("data/synth/training/" + kind + "/000000." + ext);
  }
  // The server with a key, the data root and model directory, small limits, and `extra`.
  std::unique_ptr<testing::ServerProcess> serve(const std::vector<std::string>& extra = {},
                                                const std::string& stderr_path = "") {
    std::vector<std::string> args = {
        "--model",         kModel,        "--api-key",         kKey,          "--data-root",
        dir_.file("data"), "--model-dir", dir_.file("models"), "--state-dir", dir_.file("state")};
    args.insert(args.end(), extra.begin(), extra.end());
    return std::make_unique<testing::ServerProcess>(args, true, "", 0, stderr_path);
  }
  testing::TempDir dir_;
};

using testing::message_of;
using testing::status_of;
long rss_kib(pid_t pid) {
  return testing::proc_status_kib(pid, "VmRSS");
}
json body_of(const std::string& response) {
  const size_t head = response.find("\r\n\r\n");
  return json::parse(head == std::string::npos ? "" : response.substr(head + 4), nullptr, false);
}
std::string chunk(const std::string& data, const std::string& extension = "") {
  char size[32];
  std::snprintf(size, sizeof(size), "%zx", data.size());
  return size + extension + "\r\n" + data + "\r\n";
}

// `count` connections that send `head`, then `piece` each second: how many the server closed within `seconds`.
int closed_while_trickling(int port, int count, const std::string& head, const std::string& piece, double seconds) {
  std::vector<std::unique_ptr<RawConnection>> clients;
  for (int i = 0; i < count; ++i) {
    clients.push_back(std::make_unique<RawConnection>(port));
    if (!clients.back()->send_text(head)) return 0;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // httplib's listen backlog is 5
  }
  std::atomic<bool> stop{false};
  std::thread sender([&] {
    while (!stop) {
      for (auto& c : clients) c->send_text(piece);
      std::this_thread::sleep_for(std::chrono::seconds(1));
    }
  });
  const auto start = std::chrono::steady_clock::now();
  int closed = 0;
  for (auto& c : clients)
    closed +=
        c->closed_within(seconds - std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  stop = true;
  sender.join();
  return closed;
}

// 1. A body nested 100,000 deep killed the server (a recursive copy); every JSON body is now refused past 32 levels
// while it parses, and the server goes on.
TEST_F(Hardening, DeeplyNestedJsonIsRefusedAndTheServerLives) {
  auto server = serve();
  httplib::Client c("127.0.0.1", server->port());
  c.set_read_timeout(30, 0);
  const httplib::Headers auth = {{"Authorization", "Bearer " + kKey}};
  std::string nested;
  for (int i = 0; i < 100000; ++i) nested += "{\"a\":";
  nested += "1" + std::string(100000, '}');
  auto jobs = c.Post("/v1/jobs", auth, "{\"kind\":\"eval\",\"data\":" + nested + "}", "application/json");
  ASSERT_TRUE(jobs) << "no answer: the server died";
  EXPECT_EQ(jobs->status, 400);
  EXPECT_NE(message_of(jobs).find("deeper than 32 levels"), std::string::npos) << jobs->body;
  const std::string arrays = std::string(100000, '[') + std::string(100000, ']');
  for (const char* route : {"/v1/models/load", "/v1/detect", "/v1/points"}) {
    auto r = c.Post(route, auth, arrays, "application/json");
    ASSERT_TRUE(r) << route << ": no answer";
    EXPECT_EQ(r->status, 400) << route;
    EXPECT_NE(message_of(r).find("deeper than 32"), std::string::npos) << route << ": " << r->body;
  }
  // 32 levels are JSON like any other (refused here for what they say, not for their depth).
  std::string deep32;
  for (int i = 0; i < 30; ++i) deep32 += "{\"a\":";
  deep32 += "1" + std::string(30, '}');
  auto ok_depth = c.Post("/v1/jobs", auth, "{\"kind\":\"eval\",\"data\":" + deep32 + "}", "application/json");
  ASSERT_TRUE(ok_depth);
  EXPECT_EQ(ok_depth->status, 400);
  EXPECT_EQ(message_of(ok_depth).find("deeper"), std::string::npos) << ok_depth->body;
  auto health = c.Get("/health");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->status, 200);
}

// 2. Chunked uploads sending 16 bytes a second held every connection for as long as they kept sending.
TEST_F(Hardening, ChunkedUploadsHaveADeadline) {
  auto server = serve({"--header-timeout", "2", "--max-connections", "32"});
  const int closed = closed_while_trickling(server->port(), 32,
                                            "POST /v1/points HTTP/1.1\r\nHost: x\r\nContent-Type: "
                                            "application/octet-stream\r\nTransfer-Encoding: chunked\r\n\r\n",
                                            chunk(std::string(16, '\0')), 8.0);
  EXPECT_EQ(closed, 32) << "chunked uploads at 16 B/s still held after 8 s";
  httplib::Client c("127.0.0.1", server->port());
  c.set_read_timeout(2, 0);
  auto health = c.Get("/health");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->status, 200);
}

// 3. A chunked body was buffered whole (200 MiB) before anything checked it: now 413 once it passes --max-body-mb.
TEST_F(Hardening, AChunkedBodyIsRefusedAsItPassesTheLimit) {
  auto server = serve({"--max-body-mb", "8"});
  const long rss_before = rss_kib(server->pid());
  RawConnection upload(server->port());
  ASSERT_TRUE(
      upload.send_text("POST /v1/points HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                       "Transfer-Encoding: chunked\r\n\r\n"));
  const std::string mib = chunk(std::string(1 << 20, '\0'));
  size_t sent = 0;
  long rss_peak = rss_before;
  std::string said;
  for (int i = 0; i < 200 && said.empty(); ++i) {
    const size_t n = upload.send_within(mib, 2.0);
    sent += n;
    rss_peak = std::max(rss_peak, rss_kib(server->pid()));
    said = upload.read_available();
    if (n < mib.size()) break;  // the server stopped reading
  }
  said += upload.read_response(5.0);
  EXPECT_EQ(status_of(said), 413) << said.substr(0, 300);
  EXPECT_NE(said.find("over the server's limit of 8388608 bytes"), std::string::npos) << said.substr(0, 300);
  EXPECT_LT(sent, 40u << 20) << "the server read on past its 8 MiB limit";
  EXPECT_LT(rss_peak - rss_before, 64 * 1024) << "KiB of resident memory grew";
}

// 4. A deadline that grew with the claimed Content-Length (60 MB at 256 KiB/s: 4 minutes) held 16 clients sending a
// byte a second; the deadline now follows what arrives. A length past the limit is a 413 before any body is read.
TEST_F(Hardening, TheBodyDeadlineFollowsWhatArrives) {
  auto server = serve({"--header-timeout", "2"});
  const int closed = closed_while_trickling(server->port(), 16,
                                            "POST /v1/points HTTP/1.1\r\nHost: x\r\nContent-Type: "
                                            "application/octet-stream\r\nContent-Length: 60000000\r\n\r\n",
                                            std::string(1, '\0'), 7.0);
  EXPECT_EQ(closed, 16) << "uploads claiming 60 MB at a byte a second still held after 7 s";

  RawConnection huge(server->port());
  ASSERT_TRUE(huge.send_text("POST /v1/points HTTP/1.1\r\nHost: x\r\nContent-Length: 100000000\r\n\r\n"));
  std::string said;
  EXPECT_TRUE(huge.closed_within(1.0, &said)) << "a length past the limit was not answered at once";
  EXPECT_EQ(status_of(said), 413) << said;
  EXPECT_NE(said.find("over the server's limit"), std::string::npos) << said;
}

// A grayscale PNG that says width x height and holds that many zero pixels, deflated (20,000 x 20,000: 400 MB of
// pixels in about 400 KB).
std::string png_bomb(uint32_t width, uint32_t height) {
  const auto be32 = [](uint32_t v) {
    return std::string{static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8),
                       static_cast<char>(v)};
  };
  const auto png_chunk = [&](const std::string& type, const std::string& data) {
    const std::string body = type + data;
    const uLong crc = crc32(0L, reinterpret_cast<const Bytef*>(body.data()), static_cast<uInt>(body.size()));
    return be32(static_cast<uint32_t>(data.size())) + body + be32(static_cast<uint32_t>(crc));
  };
  std::string ihdr = be32(width) + be32(height) + std::string{8, 0, 0, 0, 0};  // 8-bit grayscale
  z_stream z{};
  deflateInit(&z, 9);
  std::string compressed;
  const std::string row(width + 1, '\0');  // filter byte 0, then the row's pixels
  std::vector<char> out(1 << 16);
  for (uint32_t y = 0; y <= height; ++y) {
    z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(row.data()));
    z.avail_in = y < height ? static_cast<uInt>(row.size()) : 0;
    do {
      z.next_out = reinterpret_cast<Bytef*>(out.data());
      z.avail_out = static_cast<uInt>(out.size());
      deflate(&z, y < height ? Z_NO_FLUSH : Z_FINISH);
      compressed.append(out.data(), out.size() - z.avail_out);
    } while (z.avail_out == 0);
  }
  deflateEnd(&z);
  return std::string("\x89PNG\r\n\x1a\n", 8) + png_chunk("IHDR", ihdr) + png_chunk("IDAT", compressed) +
         png_chunk("IEND", "");
}

// 5. A 380 KiB PNG claiming 20,000 x 20,000 pixels was decoded (1.1 GiB); its header is read first now.
TEST_F(Hardening, AnImageIsMeasuredFromItsHeaderBeforeItIsDecoded) {
  auto server = serve();
  httplib::Client c("127.0.0.1", server->port());
  c.set_read_timeout(60, 0);
  const std::string bomb = png_bomb(20000, 20000);
  ASSERT_LT(bomb.size(), 1u << 20);
  const auto post = [&](const std::string& image) {
    const httplib::MultipartFormDataItems parts = {
        {"cloud", text::read_file(frame("velodyne", "bin")), "000000.bin", "application/octet-stream"},
        {"calib", text::read_file(frame("calib", "txt")), "000000.txt", "text/plain"},
        {"image", image, "000000.png", "image/png"}};
    return c.Post("/v1/detect?format=png&view=camera", parts);
  };
  const long rss_before = rss_kib(server->pid());
  const auto start = std::chrono::steady_clock::now();
  auto r = post(bomb);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 413) << r->body;
  EXPECT_NE(message_of(r).find("20000 x 20000 pixels; at most 4096 x 4096"), std::string::npos) << r->body;
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5.0);
  EXPECT_LT(rss_kib(server->pid()) - rss_before, 200 * 1024);
  // A real camera image still draws (KITTI's PNG), and bytes that are no image are a 400.
  auto drawn = post(text::read_file(frame("image_2", "png")));
  ASSERT_TRUE(drawn);
  EXPECT_EQ(drawn->status, 200) << drawn->body.substr(0, 300);
  EXPECT_EQ(drawn->get_header_value("Content-Type"), "image/png");
  auto junk = post("GIF89a not a png");
  ASSERT_TRUE(junk);
  EXPECT_EQ(junk->status, 400) << junk->body;
  EXPECT_NE(message_of(junk).find("not a PNG or JPEG image"), std::string::npos) << junk->body;
}

// 6. Past the connection cap the 503 announced 97 bytes and sent 94: the length is the body's.
TEST_F(Hardening, TheBusyAnswerIsWhole) {
  auto server = serve({"--max-connections", "4"});
  std::vector<std::unique_ptr<RawConnection>> held;
  for (int i = 0; i < 4; ++i) {
    held.push_back(std::make_unique<RawConnection>(server->port()));
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  RawConnection one_more(server->port());
  std::string said;
  ASSERT_TRUE(one_more.closed_within(2.0, &said));
  ASSERT_EQ(status_of(said), 503) << said;
  const size_t head = said.find("\r\n\r\n");
  const size_t at = said.find("Content-Length: ");
  ASSERT_TRUE(head != std::string::npos && at != std::string::npos) << said;
  EXPECT_EQ(std::stoul(said.substr(at + 16)), said.size() - head - 4) << said;
  EXPECT_TRUE(body_of(said).is_object()) << said;
}

// 7. 300 jobs were accepted in 0.6 s: past --max-queued-jobs a submit (or a resume) is a 429 with Retry-After.
TEST_F(Hardening, TheJobQueueHasACap) {
  auto server = serve({"--max-queued-jobs", "2", "--max-jobs", "1"});
  httplib::Client c("127.0.0.1", server->port());
  c.set_read_timeout(30, 0);
  const httplib::Headers auth = {{"Authorization", "Bearer " + kKey}};
  const std::string job =
      R"({"kind": "train", "config": "cpu_default", "epochs": 1, "data": [{"synthkitti": {"frames": 4, "seed": 3}}]})";
  std::optional<httplib::Response> refused;
  std::vector<long> ids;
  for (int i = 0; i < 6 && !refused; ++i) {
    auto r = c.Post("/v1/jobs", auth, job, "application/json");
    ASSERT_TRUE(r);
    if (r->status == 429) {
      refused = *r;
      break;
    }
    ASSERT_EQ(r->status, 201) << r->body;
    ids.push_back(json::parse(r->body)["id"].get<long>());
  }
  ASSERT_TRUE(refused) << "six jobs accepted with --max-queued-jobs 2";
  EXPECT_EQ(refused->get_header_value("Retry-After"), "60");
  EXPECT_NE(refused->body.find("--max-queued-jobs 2"), std::string::npos) << refused->body;
  auto queued = c.Get("/v1/jobs?state=queued", auth);
  ASSERT_TRUE(queued);
  EXPECT_LE(json::parse(queued->body)["jobs"].size(), 2u);
  EXPECT_LE(ids.size(), 3u);  // two waiting, and one that may have started
  for (long id : ids) c.Delete("/v1/jobs/" + std::to_string(id), auth);
}

// 8. A 5,000-character set name was a 500 whose message held the server's path; names are checked first, and no
// file system error tells a path.
TEST_F(Hardening, LongAndOptionLikeNamesAre400sThatTellNoServerPath) {
  auto server = serve();
  httplib::Client c("127.0.0.1", server->port());
  const httplib::Headers auth = {{"Authorization", "Bearer " + kKey}};
  const std::string root = dir_.file("data/synth");
  auto r = c.Get("/v1/frames?root=" + root + "&set=" + std::string(5000, 'A'));
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 400) << r->body;
  EXPECT_EQ(r->body.find("ImageSets"), std::string::npos) << r->body;
  auto option = c.Get("/v1/frames?root=" + root + "&set=--help");
  ASSERT_TRUE(option);
  EXPECT_EQ(option->status, 400) << option->body;
  // A split named like an option would reach a job step's command line.
  auto split = c.Post("/v1/jobs", auth, R"({"kind": "eval", "data": {"root": ")" + root + R"(", "split": "--help"}})",
                      "application/json");
  ASSERT_TRUE(split);
  EXPECT_EQ(split->status, 400) << split->body;
  EXPECT_NE(message_of(split).find("data.split must be a name"), std::string::npos) << split->body;
}

// 9. A header holding a NUL was cut there by httplib ("Bearer KEY\0junk" passed); the Bearer scheme is
// case-insensitive.
TEST_F(Hardening, HeadersWithNulBytesAreRefusedAndTheSchemeIsCaseInsensitive) {
  auto server = serve();
  const auto resume = [&](const std::string& authorization) {
    RawConnection raw(server->port());
    raw.send_text("POST /v1/jobs/999/resume HTTP/1.1\r\nHost: x\r\nAuthorization: " + authorization +
                  "\r\nContent-Length: 0\r\n\r\n");
    return raw.read_response(5.0);
  };
  const std::string nul = resume("Bearer " + kKey + std::string(1, '\0') + "junk");
  EXPECT_EQ(status_of(nul), 400) << nul;
  EXPECT_NE(nul.find("header 'Authorization' holds a NUL byte"), std::string::npos) << nul;
  // Past auth, the job does not exist: 404.
  for (const std::string scheme : {"Bearer ", "bearer ", "BEARER ", "Bearer   "})
    EXPECT_EQ(status_of(resume(scheme + kKey)), 404) << scheme;
  EXPECT_EQ(status_of(resume("Basic " + kKey)), 401);
  EXPECT_EQ(status_of(resume("Bearer wrong")), 401);
}

// A NUL inside a JSON path named another file (the part before it); a 0-byte file by path was a 200 with no points
// where an empty upload is a 400; a long request line was a 414 whose body said 400.
TEST_F(Hardening, NulPathsEmptyCloudsAndLongUrlsGetTheirOwnErrors) {
  auto server = serve();
  httplib::Client c("127.0.0.1", server->port());
  const json with_nul = {{"path", frame("velodyne", "bin") + std::string(1, '\0') + "junk"}};
  auto nul = c.Post("/v1/detect", with_nul.dump(), "application/json");
  ASSERT_TRUE(nul);
  EXPECT_EQ(nul->status, 400) << nul->body;
  EXPECT_NE(message_of(nul).find("holds a NUL byte"), std::string::npos) << nul->body;
  for (const char* route : {"/v1/detect", "/v1/points"}) {
    auto by_path = c.Post(route, json({{"path", dir_.file("data/empty.bin")}}).dump(), "application/json");
    ASSERT_TRUE(by_path);
    EXPECT_EQ(by_path->status, 400) << route << ": " << by_path->body;
    EXPECT_NE(message_of(by_path).find("holds no points"), std::string::npos) << by_path->body;
    auto upload = c.Post(route, "", "application/octet-stream");
    ASSERT_TRUE(upload);
    EXPECT_EQ(upload->status, 400) << route << ": " << upload->body;
  }
  auto long_url = c.Get("/v1/frames?root=" + std::string(9000, 'A'));
  ASSERT_TRUE(long_url);
  EXPECT_EQ(long_url->status, 414);
  const json body = json::parse(long_url->body, nullptr, false);
  ASSERT_TRUE(body.is_object()) << long_url->body;
  EXPECT_EQ(body["error"]["code"], 414);
  EXPECT_EQ(body["error"]["type"], "uri_too_long");
}

// A damaged checkpoint named as a job's init (or an eval's model) was accepted and failed only when the job ran;
// a byte changed in a ZIP local header (outside every CRC) loaded.
TEST_F(Hardening, DamagedCheckpointsAreRefusedWhenNamed) {
  const std::string bytes = text::read_file(kModel);
  std::string damaged = bytes;
  damaged[bytes.size() / 2] = static_cast<char>(damaged[bytes.size() / 2] ^ 0x5a);  // inside a tensor's record
  text::write_file_atomic(dir_.file("models/damaged.ckpt"), damaged);
  std::string local = bytes;
  ASSERT_EQ(local.compare(0, 4, "PK\x03\x04"), 0);
  local[32] = static_cast<char>(local[32] ^ 0x01);  // the first record's name, as its local header repeats it
  text::write_file_atomic(dir_.file("models/local_header.ckpt"), local);
  auto server = serve();
  httplib::Client c("127.0.0.1", server->port());
  c.set_read_timeout(60, 0);
  const httplib::Headers auth = {{"Authorization", "Bearer " + kKey}};
  const std::string data = R"("data": [{"synthkitti": {"frames": 4, "seed": 3}}])";
  for (const std::string name : {"damaged.ckpt", "local_header.ckpt"}) {
    auto train =
        c.Post("/v1/jobs", auth,
               R"({"kind": "train", "config": "cpu_default", "init": {"name": ")" + name + R"("}, )" + data + "}",
               "application/json");
    ASSERT_TRUE(train);
    EXPECT_EQ(train->status, 422) << name << ": " << train->body;
    EXPECT_NE(message_of(train).find("init: the checkpoint is not usable"), std::string::npos) << train->body;
    auto eval =
        c.Post("/v1/jobs", auth,
               R"({"kind": "eval", "model": {"name": ")" + name + R"("}, "data": {"synthkitti": {"frames": 4}}})",
               "application/json");
    ASSERT_TRUE(eval);
    EXPECT_EQ(eval->status, 422) << name << ": " << eval->body;
    auto load = c.Post("/v1/models/load", auth, json({{"name", name}}).dump(), "application/json");
    ASSERT_TRUE(load);
    EXPECT_EQ(load->status, 422) << name << ": " << load->body;
  }
  auto ready = c.Get("/ready");
  ASSERT_TRUE(ready);
  EXPECT_EQ(ready->status, 200);  // the loaded model serves on
  auto healthy =
      c.Post("/v1/jobs", auth,
             R"({"kind": "train", "config": "cpu_default", "init": {"name": "cpu_default.ckpt"}, )" + data + "}",
             "application/json");
  ASSERT_TRUE(healthy);
  EXPECT_EQ(healthy->status, 201) << healthy->body;
  if (healthy->status == 201)
    c.Delete("/v1/jobs/" + std::to_string(json::parse(healthy->body)["id"].get<long>()), auth);
}

// A database truncated to 0 bytes opened as a new one without a word.
TEST_F(Hardening, AnEmptiedJobDatabaseIsSaidAtStart) {
  fs::create_directories(dir_.file("state/jobs/1"));
  fs::create_directories(dir_.file("state/jobs/2"));
  std::ofstream(dir_.file("state/jobs.sqlite")).flush();
  { auto server = serve({}, dir_.file("stderr.txt")); }
  const std::string said = text::read_file(dir_.file("stderr.txt"));
  EXPECT_NE(said.find("jobs.sqlite is empty (0 bytes): starting with no job records; 2 job directories"),
            std::string::npos)
      << said;
}

// Chunked bodies, as a property: a cloud sent in random chunks (sizes from 1 byte to 64 KiB, some with chunk
// extensions, as octet-stream or as a multipart part) comes back whole from /v1/points; the same bodies past a
// random --max-body-mb-sized limit are refused with 413, whatever the chunking.
TEST_F(Hardening, RandomChunkingsArriveWholeOrAreRefusedPastTheLimit) {
  auto server = serve({"--max-body-mb", "1"});
  const std::string cloud = text::read_file(frame("velodyne", "bin")).substr(0, 600000);  // 37,500 points
  std::mt19937 rng(29);
  const auto send_chunked = [&](const std::string& head, const std::string& body) {
    RawConnection raw(server->port());
    std::string wire = head;
    for (size_t at = 0; at < body.size();) {
      const size_t n = std::min(body.size() - at, size_t{1} + rng() % (rng() % 4 == 0 ? 16 : 65536));
      wire += chunk(body.substr(at, n), rng() % 5 == 0 ? ";name=value" : "");
      at += n;
    }
    wire += "0\r\n\r\n";
    raw.send_within(wire, 10.0);
    return raw.read_response(20.0);
  };
  for (int trial = 0; trial < 24; ++trial) {
    const bool multipart = trial % 3 == 2;
    const size_t points = 1 + rng() % (cloud.size() / 16);
    const std::string body_points = cloud.substr(0, points * 16);
    std::string head = "POST /v1/points HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n";
    std::string body = body_points;
    if (multipart) {
      head += "Content-Type: multipart/form-data; boundary=voxeldboundary\r\n\r\n";
      body =
          "--voxeldboundary\r\nContent-Disposition: form-data; name=\"cloud\"; filename=\"a.bin\"\r\n"
          "Content-Type: application/octet-stream\r\n\r\n" +
          body_points + "\r\n--voxeldboundary--\r\n";
    } else {
      head += "Content-Type: application/octet-stream\r\n\r\n";
    }
    const std::string said = send_chunked(head, body);
    ASSERT_EQ(status_of(said), 200) << "trial " << trial << ": " << said.substr(0, 300);
    EXPECT_NE(said.find("X-Voxeld-Points: " + std::to_string(points) + "\r\n"), std::string::npos) << trial;
    const size_t start = said.find("\r\n\r\n") + 4;
    EXPECT_TRUE(said.compare(start, std::string::npos, body_points) == 0) << "trial " << trial << ": bytes differ";
  }
  // The cut httplib's streaming multipart parser refused: a first piece shorter than the boundary line.
  const std::string part = "--voxeldboundary\r\nContent-Disposition: form-data; name=\"cloud\"\r\n\r\n" +
                           cloud.substr(0, 1600) + "\r\n--voxeldboundary--\r\n";
  for (size_t cut = 1; cut < 20; ++cut) {
    RawConnection raw(server->port());
    raw.send_text(
        "POST /v1/points HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
        "Content-Type: multipart/form-data; boundary=voxeldboundary\r\n\r\n" +
        chunk(part.substr(0, cut)) + chunk(part.substr(cut)) + "0\r\n\r\n");
    const std::string said = raw.read_response(10.0);
    EXPECT_EQ(status_of(said), 200) << "first piece of " << cut << " bytes: " << said.substr(0, 300);
  }
  // Past 1 MiB: refused, whatever the chunking, and the server answers the next request.
  for (int trial = 0; trial < 6; ++trial) {
    const std::string big = cloud + cloud.substr(0, (1 << 20) - cloud.size() + 1 + rng() % 100000);
    const std::string said = send_chunked(
        "POST /v1/points HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: chunked\r\n"
        "Content-Type: application/octet-stream\r\n\r\n",
        big);
    EXPECT_EQ(status_of(said), 413) << "trial " << trial << ": " << said.substr(0, 300);
  }
  httplib::Client c("127.0.0.1", server->port());
  auto health = c.Get("/health");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->status, 200);
}

}  // namespace
}  // namespace voxeld
