// A small deterministic random source for the simulator: the same seed gives the same numbers on every
// platform and standard library (std::normal_distribution and friends are implementation-defined).
#pragma once

#include <cmath>
#include <cstdint>

namespace voxeld::sim {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// xoshiro256** seeded through splitmix64.
class Rng {
 public:
  explicit Rng(uint64_t seed) {
    for (uint64_t& s : state_) s = seed = splitmix64(seed);
  }
  // A generator for one stream of a seed (a frame, a sub-task), independent of the others.
  static Rng stream(uint64_t seed, uint64_t stream) { return Rng(splitmix64(seed) ^ splitmix64(~stream * 31 + 7)); }

  uint64_t next() {
    const uint64_t result = rotl(state_[1] * 5, 7) * 9;
    const uint64_t t = state_[1] << 17;
    state_[2] ^= state_[0];
    state_[3] ^= state_[1];
    state_[1] ^= state_[2];
    state_[0] ^= state_[3];
    state_[2] ^= t;
    state_[3] = rotl(state_[3], 45);
    return result;
  }
  // [0, 1)
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  int integer(int lo, int hi_inclusive) {
    return lo + static_cast<int>(uniform() * static_cast<double>(hi_inclusive - lo + 1));
  }
  bool chance(double p) { return uniform() < p; }
  // Box-Muller; one value a call keeps it stateless.
  double normal(double mean = 0.0, double sigma = 1.0) {
    const double u1 = 1.0 - uniform(), u2 = uniform();
    return mean + sigma * std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t state_[4];
};

}  // namespace voxeld::sim
