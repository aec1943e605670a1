// Surround detection on every other real full scan of ../shared (support/surround_check.h; the benchmarks'
// tests/bench/long_checks.cpp run it on all of them).
#include <gtest/gtest.h>

#include "support/surround_check.h"

namespace voxeld {
namespace {

TEST(Surround, QuarterTurnsOfRealScansGiveTheCarsAheadAndFindTheCarsBehind) {
  testing::check_surround_on_real_scans(2);
}

}  // namespace
}  // namespace voxeld
