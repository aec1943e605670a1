// Where a data-parallel rank finds its peers: --master HOST:PORT and torchrun's variables, checked before any
// process group exists.
#include <gtest/gtest.h>

#include <cstdlib>

#include "common/error.h"
#include "net/distributed.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

TEST(DistributedOptions, MasterIsHostColonPortOrBracketedIpv6) {
  DistributedOptions o;
  parse_master("10.0.0.1:29501", o);
  EXPECT_EQ(o.master_addr, "10.0.0.1");
  EXPECT_EQ(o.master_port, 29501);
  parse_master("[fe80::1]:1234", o);
  EXPECT_EQ(o.master_addr, "fe80::1");
  EXPECT_EQ(o.master_port, 1234);
  EXPECT_VOXELD_ERROR(parse_master("fe80::1:1234", o), "expected HOST:PORT");
  EXPECT_VOXELD_ERROR(parse_master(":29500", o), "no host before the port");
  EXPECT_VOXELD_ERROR(parse_master("host:", o), "empty, expected an integer");
  EXPECT_VOXELD_ERROR(parse_master("host:99999999999", o), "out of range");
}

TEST(DistributedOptions, RangesAreChecked) {
  DistributedOptions o;
  o.world_size = 4, o.rank = 3;
  EXPECT_NO_THROW(validate(o));
  o.rank = 4;
  EXPECT_VOXELD_ERROR(validate(o), "--rank 4: must be in [0, 3] for --world-size 4");
  o.rank = 0, o.master_port = 0;
  EXPECT_VOXELD_ERROR(validate(o), "--master port 0");
  o.master_port = 29500, o.timeout_seconds = 0;
  EXPECT_VOXELD_ERROR(validate(o), "--dist-timeout");
}

TEST(DistributedOptions, TorchrunVariablesFillWhatTheCommandLineLeftUnset) {
  setenv("WORLD_SIZE", "3", 1);
  setenv("RANK", "2", 1);
  setenv("MASTER_ADDR", "node0", 1);
  setenv("MASTER_PORT", "29600", 1);
  DistributedOptions o;
  EXPECT_TRUE(read_distributed_environment(o, false, false, false));
  EXPECT_EQ(o.world_size, 3);
  EXPECT_EQ(o.rank, 2);
  EXPECT_EQ(o.master_addr, "node0");
  EXPECT_EQ(o.master_port, 29600);
  // Given options win: the variables do not overwrite them.
  DistributedOptions given;
  given.world_size = 2, given.rank = 1;
  read_distributed_environment(given, true, true, true);
  EXPECT_EQ(given.world_size, 2);
  EXPECT_EQ(given.rank, 1);
  EXPECT_EQ(given.master_addr, "127.0.0.1");
  setenv("RANK", "one", 1);
  DistributedOptions bad;
  EXPECT_VOXELD_ERROR(read_distributed_environment(bad, false, false, false), "$RANK: 'one' is not an integer");
  for (const char* name : {"WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"}) unsetenv(name);
  DistributedOptions none;
  EXPECT_FALSE(read_distributed_environment(none, false, false, false));
  EXPECT_EQ(none.world_size, 1);
}

}  // namespace
}  // namespace voxeld
