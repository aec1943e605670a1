// Vector helpers of the CPU kernels (sparse_ops.cpp, train_kernels.cpp): 16 floats as one value, and function
// clones for AVX-512 and AVX2 picked when the binary starts. Internal to model/net.
#pragma once

#include <cstring>

// A kernel's entry point cloned for AVX-512, AVX2 and a portable default.
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define VOXELD_VECTOR_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define VOXELD_VECTOR_CLONES
#endif
// The bodies are inlined into each clone, so each is compiled for that clone's instruction set.
#if defined(__GNUC__)
#define VOXELD_INLINE_BODY __attribute__((always_inline)) inline
#else
#define VOXELD_INLINE_BODY inline
#endif

namespace voxeld::net::simd {

// 16 floats as one value: an AVX-512 register, two AVX2 or four SSE registers, as the clone compiles it. The
// helpers taking and returning it are always inlined, so the vector ABI GCC warns about never applies.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
typedef float Floats16 __attribute__((vector_size(64)));
VOXELD_INLINE_BODY Floats16 load16(const float* p) {
  Floats16 v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
VOXELD_INLINE_BODY void store16(float* p, Floats16 v) {
  std::memcpy(p, &v, sizeof(v));
}
VOXELD_INLINE_BODY Floats16 max16(Floats16 a, Floats16 b) {
  return a > b ? a : b;
}

}  // namespace voxeld::net::simd
