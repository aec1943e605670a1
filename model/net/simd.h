// Vector helpers of the CPU kernels (sparse_ops.cpp, train_kernels.cpp): 16 floats as one value, and function
// clones for AVX-512 and AVX2 picked when the binary starts. Internal to model/net.
#pragma once

#include <cstdint>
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

// 16 floats as one value, held as two 8-float halves: GCC keeps a vector of its target's register width (or
// narrower) in registers, but lowers a 64-byte vector in an AVX2 clone to stack slots moved 8 bytes at a time
// through general registers (perf: the AVX2 sparse convolution ran at 6-10 GFLOP/s that way). Two 32-byte halves
// are two AVX2 registers, two AVX-512VL ymm registers or four SSE registers. The helpers are always inlined, so the
// vector ABI GCC warns about never applies.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
typedef float Floats8 __attribute__((vector_size(32)));
typedef int32_t Ints8 __attribute__((vector_size(32)));

struct Floats16 {
  Floats8 lo, hi;
  VOXELD_INLINE_BODY float operator[](int i) const { return i < 8 ? lo[i] : hi[i - 8]; }
};
// 16 int32 lanes: a comparison's mask (all ones where true) or 16 small integers.
struct Ints16 {
  Ints8 lo, hi;
  VOXELD_INLINE_BODY int32_t operator[](int i) const { return i < 8 ? lo[i] : hi[i - 8]; }
};

VOXELD_INLINE_BODY Floats16 operator+(Floats16 a, Floats16 b) {
  return {a.lo + b.lo, a.hi + b.hi};
}
VOXELD_INLINE_BODY Floats16 operator*(Floats16 a, float s) {
  return {a.lo * s, a.hi * s};
}
VOXELD_INLINE_BODY Floats16& operator+=(Floats16& a, Floats16 b) {
  a.lo += b.lo, a.hi += b.hi;
  return a;
}
VOXELD_INLINE_BODY Ints16 operator>(Floats16 a, Floats16 b) {
  return {a.lo > b.lo, a.hi > b.hi};
}
// Lane by lane: a where the mask is set, else b.
VOXELD_INLINE_BODY Floats16 select16(Ints16 mask, Floats16 a, Floats16 b) {
  return {mask.lo ? a.lo : b.lo, mask.hi ? a.hi : b.hi};
}
VOXELD_INLINE_BODY Ints16 select16(Ints16 mask, Ints16 a, Ints16 b) {
  return {mask.lo ? a.lo : b.lo, mask.hi ? a.hi : b.hi};
}
VOXELD_INLINE_BODY Ints16 splat16(int32_t v) {
  return {Ints8{} + v, Ints8{} + v};
}
VOXELD_INLINE_BODY Floats16 load16(const float* p) {
  Floats16 v;
  std::memcpy(&v.lo, p, sizeof(v.lo));
  std::memcpy(&v.hi, p + 8, sizeof(v.hi));
  return v;
}
VOXELD_INLINE_BODY void store16(float* p, Floats16 v) {
  std::memcpy(p, &v.lo, sizeof(v.lo));
  std::memcpy(p + 8, &v.hi, sizeof(v.hi));
}
VOXELD_INLINE_BODY Floats16 max16(Floats16 a, Floats16 b) {
  return select16(a > b, a, b);
}

}  // namespace voxeld::net::simd
