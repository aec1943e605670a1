// The chunked-body framing check the server's connection stream applies as httplib reads (server/http).
#include "http/chunk_framing.h"

#include <gtest/gtest.h>

#include <string>
#include <vector>

using voxeld::http::ChunkFraming;

namespace {

// Feeds `body` in pieces of `piece` bytes; how many bytes were taken before the framing ended or broke.
size_t feed(ChunkFraming& f, const std::string& body, size_t piece) {
  size_t taken = 0;
  while (taken < body.size() && !f.done() && !f.failed()) {
    const size_t n = std::min(piece, body.size() - taken);
    const size_t ok = f.accept(body.data() + taken, n);
    taken += ok;
    if (ok < n) break;
  }
  return taken;
}

}  // namespace

TEST(ChunkFraming, WellFramedBodiesEndWhereTheirLastChunkEnds) {
  const std::string next = "GET /health HTTP/1.1\r\n\r\n";
  for (const std::string& body : std::vector<std::string>{
           "5\r\nhello\r\n0\r\n\r\n", "A;name=value\r\n0123456789\r\n0\r\n\r\n", "3 ; x\r\nabc\r\n0;last\r\n\r\n",
           "0000000000000002\r\nab\r\n0\r\nExpires: never\r\nX: y\r\n\r\n", "1\r\n\n\r\n0\r\n\r\n"}) {
    for (size_t piece : {1, 3, 4096}) {
      ChunkFraming f;
      EXPECT_EQ(feed(f, body + next, piece), body.size()) << body << " in pieces of " << piece;
      EXPECT_TRUE(f.done()) << body;
      EXPECT_FALSE(f.failed()) << f.error();
    }
  }
}

TEST(ChunkFraming, BadFramingStopsAtTheFirstByteThatBreaksIt) {
  struct Case {
    std::string body, says;
    size_t good;  // bytes taken before the one that breaks it
  };
  const std::vector<Case> cases = {
      {"-10\r\n", "start with a hex digit, not '-'", 0},
      {"+5\r\nhello\r\n", "start with a hex digit, not '+'", 0},
      {"1x\r\nz\r\n", "holds 'x'", 1},
      {"5\nhello\r\n", "must end in CRLF", 1},
      {"5\r\nhelloX\r\n", "followed by CRLF (its size says 5 bytes)", 8},
      {"5\r\nhello\rX", "followed by CRLF", 9},
      {"11111111111111111\r\n", "more than 16 hex digits", 16},
      {"5;a\x01\r\n", "extension holds 0x01", 3},
      {"0\r\nX: \x7f\r\n\r\n", "trailer holds 0x7f", 6},
      {"0\r\n\r\r", "must end in CRLF", 4},
      {"\r\n", "start with a hex digit, not 0x0d", 0},
  };
  for (const Case& c : cases) {
    for (size_t piece : {1, 4096}) {
      ChunkFraming f;
      EXPECT_EQ(feed(f, c.body, piece), c.good) << c.body;
      ASSERT_TRUE(f.failed()) << c.body;
      EXPECT_NE(f.error().find(c.says), std::string::npos) << c.body << ": " << f.error();
      EXPECT_EQ(f.accept("0", 1), 0u) << "a broken framing takes nothing more";
    }
  }
}

TEST(ChunkFraming, LinesAndTrailersAreBounded) {
  ChunkFraming line;
  const std::string long_extension = "1;" + std::string(5000, 'e') + "\r\n";
  EXPECT_EQ(feed(line, long_extension, 512), 4096u);
  EXPECT_NE(line.error().find("line over 4096 bytes"), std::string::npos) << line.error();

  ChunkFraming trailers;
  std::string body = "0\r\n";
  for (int i = 0; i < 2000; ++i) body += "X-Trailer: " + std::to_string(i) + "\r\n";
  feed(trailers, body + "\r\n", 4096);
  EXPECT_TRUE(trailers.failed());
  EXPECT_NE(trailers.error().find("trailers over"), std::string::npos) << trailers.error();
}
