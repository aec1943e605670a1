// Vector helpers of the CPU kernels (sparse_ops.cpp, train_kernels.cpp): 16 floats (or doubles) as one value, and
// function clones for AVX-512 and AVX2 picked when the binary starts. Internal to model/net.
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
template <typename Mask>
Mask splat16(int32_t v);
template <>
VOXELD_INLINE_BODY Ints16 splat16<Ints16>(int32_t v) {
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

// 16 doubles, as four 4-double quarters, with their comparison masks (int64 lanes): the kernels' float64
// instances, which check the training path against the reference without float32's rounding (train_kernels.h).
typedef double Doubles4 __attribute__((vector_size(32)));
typedef int64_t Longs4 __attribute__((vector_size(32)));

struct Doubles16 {
  Doubles4 q[4];
  VOXELD_INLINE_BODY double operator[](int i) const { return q[i / 4][i % 4]; }
};
struct Longs16 {
  Longs4 q[4];
  VOXELD_INLINE_BODY int64_t operator[](int i) const { return q[i / 4][i % 4]; }
};

VOXELD_INLINE_BODY Doubles16 operator+(Doubles16 a, Doubles16 b) {
  for (int i = 0; i < 4; ++i) a.q[i] += b.q[i];
  return a;
}
VOXELD_INLINE_BODY Doubles16 operator*(Doubles16 a, double s) {
  for (int i = 0; i < 4; ++i) a.q[i] *= s;
  return a;
}
VOXELD_INLINE_BODY Doubles16& operator+=(Doubles16& a, Doubles16 b) {
  for (int i = 0; i < 4; ++i) a.q[i] += b.q[i];
  return a;
}
VOXELD_INLINE_BODY Longs16 operator>(Doubles16 a, Doubles16 b) {
  Longs16 m;
  for (int i = 0; i < 4; ++i) m.q[i] = a.q[i] > b.q[i];
  return m;
}
VOXELD_INLINE_BODY Doubles16 select16(Longs16 mask, Doubles16 a, Doubles16 b) {
  for (int i = 0; i < 4; ++i) a.q[i] = mask.q[i] ? a.q[i] : b.q[i];
  return a;
}
VOXELD_INLINE_BODY Longs16 select16(Longs16 mask, Longs16 a, Longs16 b) {
  for (int i = 0; i < 4; ++i) a.q[i] = mask.q[i] ? a.q[i] : b.q[i];
  return a;
}
template <>
VOXELD_INLINE_BODY Longs16 splat16<Longs16>(int32_t v) {
  Longs16 m;
  for (int i = 0; i < 4; ++i) m.q[i] = Longs4{} + static_cast<int64_t>(v);
  return m;
}
VOXELD_INLINE_BODY Doubles16 load16(const double* p) {
  Doubles16 v;
  std::memcpy(&v.q[0], p, sizeof(v.q));
  return v;
}
VOXELD_INLINE_BODY void store16(double* p, Doubles16 v) {
  std::memcpy(p, &v.q[0], sizeof(v.q));
}
VOXELD_INLINE_BODY Doubles16 max16(Doubles16 a, Doubles16 b) {
  return select16(a > b, a, b);
}

// The vector and mask types of a kernel's scalar type.
template <typename T>
struct Lanes;
template <>
struct Lanes<float> {
  using Values = Floats16;
  using Mask = Ints16;
};
template <>
struct Lanes<double> {
  using Values = Doubles16;
  using Mask = Longs16;
};

}  // namespace voxeld::net::simd
