#include "net/train_kernels.h"

#include <ATen/record_function.h>
#include <omp.h>

#include <algorithm>
#include <cstdint>
#include <type_traits>
#include <vector>

#include "common/error.h"
#include "net/simd.h"

namespace voxeld::net {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

constexpr int64_t kMaxWidth = 128;

// Calls f with a zero of the tensor's element type, float64 or float32.
template <typename F>
void with_element_type(const torch::Tensor& t, F&& f) {
  if (t.scalar_type() == torch::kFloat64)
    f(0.0);
  else
    f(0.0f);
}
constexpr uint8_t kNoNeighbour = 255;

// Sums of many small terms: each thread adds into a block (of the kernel's type) over a chunk of rows, then the
// block into its double total, so the rounding of a sum over tens of thousands of sites stays that of a few hundred.
template <typename T>
struct BlockedSum {
  std::vector<T> block;
  std::vector<double> total;
  explicit BlockedSum(size_t n) : block(n, T{0}), total(n, 0.0) {}
  void flush() {
    for (size_t i = 0; i < block.size(); ++i) total[i] += block[i], block[i] = T{0};
  }
};
// Each thread's totals added into one tensor of the kernel's type and the given shape.
template <typename T>
torch::Tensor sum_of(const std::vector<BlockedSum<T>>& parts, torch::IntArrayRef shape) {
  torch::Tensor out = torch::empty(shape, std::is_same_v<T, double> ? torch::kFloat64 : torch::kFloat32);
  T* o = out.data_ptr<T>();
  for (size_t i = 0; i < static_cast<size_t>(out.numel()); ++i) {
    double s = 0;
    for (const BlockedSum<T>& p : parts) s += p.total[i];
    o[i] = static_cast<T>(s);
  }
  return out;
}

// ---- sparse convolution: the weight gradient ----

using simd::load16;
using simd::max16;
using simd::select16;
using simd::splat16;
using simd::store16;

constexpr int64_t kRowsPerChunk = 256;

// One kernel offset's (input row, output site) pairs of a chunk of output sites: grad_W[k] (Cin, Cout) +=
// sum over the pairs of x_row (x) gy_o. Cout = 16 * B; the accumulators of TI input channels stay in registers
// over the pairs (TI * B vectors), so each pair costs loads and FMAs, not the stores of a product in memory.
template <typename T, int B>
VOXELD_INLINE_BODY void weight_grad_pairs(int64_t pairs, const int32_t* rows, const int32_t* outs, int64_t cin,
                                          const T* x, const T* gy, T* acc) {
  using Values = typename simd::Lanes<T>::Values;
  constexpr int64_t cout = 16 * B;
  constexpr int64_t ti = B >= 4 ? 1 : 4 / B;
  int64_t i = 0;
  for (; i + ti <= cin; i += ti) {
    Values a[ti][B] = {};
    for (int64_t p = 0; p < pairs; ++p) {
      const T* xr = x + static_cast<int64_t>(rows[p]) * cin + i;
      const T* g = gy + static_cast<int64_t>(outs[p]) * cout;
      for (int b = 0; b < B; ++b) {
        const Values gv = load16(g + 16 * b);
        for (int64_t q = 0; q < ti; ++q) a[q][b] += gv * xr[q];
      }
    }
    for (int64_t q = 0; q < ti; ++q)
      for (int b = 0; b < B; ++b)
        store16(acc + (i + q) * cout + 16 * b, load16(acc + (i + q) * cout + 16 * b) + a[q][b]);
  }
  for (; i < cin; ++i) {
    Values a[B] = {};
    for (int64_t p = 0; p < pairs; ++p) {
      const T xv = x[static_cast<int64_t>(rows[p]) * cin + i];
      const T* g = gy + static_cast<int64_t>(outs[p]) * cout;
      for (int b = 0; b < B; ++b) a[b] += load16(g + 16 * b) * xv;
    }
    for (int b = 0; b < B; ++b) store16(acc + i * cout + 16 * b, load16(acc + i * cout + 16 * b) + a[b]);
  }
}

template <typename T>
VOXELD_INLINE_BODY void weight_grad_pairs_any(int64_t pairs, const int32_t* rows, const int32_t* outs, int64_t cin,
                                              int64_t cout, const T* x, const T* gy, T* acc) {
  for (int64_t p = 0; p < pairs; ++p) {
    const T* xr = x + static_cast<int64_t>(rows[p]) * cin;
    const T* g = gy + static_cast<int64_t>(outs[p]) * cout;
    for (int64_t i = 0; i < cin; ++i)
      for (int64_t j = 0; j < cout; ++j) acc[i * cout + j] += xr[i] * g[j];
  }
}

// The weight gradient of output sites [first, last) (at most kRowsPerChunk) into acc (K, Cin, Cout): their pairs
// listed by kernel offset, then each offset's pairs at once. pair_rows, pair_outs: K * kRowsPerChunk scratch each.
template <typename T>
VOXELD_INLINE_BODY void weight_grad_rows_of(int64_t first, int64_t last, int64_t kernel, int64_t cin, int64_t cout,
                                            const int64_t* nb, const T* x, const T* gy, T* acc, int32_t* pair_rows,
                                            int32_t* pair_outs, int64_t* counts) {
  for (int64_t k = 0; k < kernel; ++k) counts[k] = 0;
  for (int64_t o = first; o < last; ++o)
    for (int64_t k = 0; k < kernel; ++k) {
      const int64_t row = nb[o * kernel + k];
      if (row < 0) continue;
      const int64_t slot = k * kRowsPerChunk + counts[k]++;
      pair_rows[slot] = static_cast<int32_t>(row);
      pair_outs[slot] = static_cast<int32_t>(o);
    }
  for (int64_t k = 0; k < kernel; ++k) {
    const int32_t* rows = pair_rows + k * kRowsPerChunk;
    const int32_t* outs = pair_outs + k * kRowsPerChunk;
    T* a = acc + k * cin * cout;
    if (cout == 16)
      weight_grad_pairs<T, 1>(counts[k], rows, outs, cin, x, gy, a);
    else if (cout == 32)
      weight_grad_pairs<T, 2>(counts[k], rows, outs, cin, x, gy, a);
    else if (cout == 64)
      weight_grad_pairs<T, 4>(counts[k], rows, outs, cin, x, gy, a);
    else
      weight_grad_pairs_any<T>(counts[k], rows, outs, cin, cout, x, gy, a);
  }
}

VOXELD_VECTOR_CLONES
void weight_grad_rows(int64_t first, int64_t last, int64_t kernel, int64_t cin, int64_t cout, const int64_t* nb,
                      const float* x, const float* gy, float* acc, int32_t* pair_rows, int32_t* pair_outs,
                      int64_t* counts) {
  weight_grad_rows_of<float>(first, last, kernel, cin, cout, nb, x, gy, acc, pair_rows, pair_outs, counts);
}
// Float64 only checks the training path against the reference: not cloned.
void weight_grad_rows(int64_t first, int64_t last, int64_t kernel, int64_t cin, int64_t cout, const int64_t* nb,
                      const double* x, const double* gy, double* acc, int32_t* pair_rows, int32_t* pair_outs,
                      int64_t* counts) {
  weight_grad_rows_of<double>(first, last, kernel, cin, cout, nb, x, gy, acc, pair_rows, pair_outs, counts);
}

// grad_W (K, Cin, Cout) of sparse_conv: sum over the rulebook's (input, output) pairs of x_i (x) gy_o.
template <typename T>
torch::Tensor sparse_conv_weight_grad(const torch::Tensor& x, const torch::Tensor& gy, const torch::Tensor& nb) {
  RECORD_FUNCTION("voxeld::sparse_conv_weight_grad", c10::ArrayRef<c10::IValue>{});
  const int64_t m = nb.size(0), kernel = nb.size(1), cin = x.size(1), cout = gy.size(1);
  const int64_t* table = nb.data_ptr<int64_t>();
  const T* xp = x.data_ptr<T>();
  const T* gp = gy.data_ptr<T>();
  std::vector<BlockedSum<T>> parts(static_cast<size_t>(omp_get_max_threads()),
                                   BlockedSum<T>(static_cast<size_t>(kernel * cin * cout)));
#pragma omp parallel
  {
    BlockedSum<T>& mine = parts[static_cast<size_t>(omp_get_thread_num())];
    std::vector<int32_t> pair_rows(static_cast<size_t>(kernel * kRowsPerChunk)), pair_outs(pair_rows.size());
    std::vector<int64_t> counts(static_cast<size_t>(kernel));
#pragma omp for schedule(static)
    for (int64_t first = 0; first < m; first += kRowsPerChunk) {
      weight_grad_rows(first, std::min(m, first + kRowsPerChunk), kernel, cin, cout, table, xp, gp, mine.block.data(),
                       pair_rows.data(), pair_outs.data(), counts.data());
      mine.flush();
    }
  }
  return sum_of(parts, {kernel, cin, cout});
}

struct SparseConvFunction : torch::autograd::Function<SparseConvFunction> {
  // features (N, Cin), weight (K, Cin, Cout), neighbours (M, K) -> (M, Cout)
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& features, const torch::Tensor& weight,
                               const torch::Tensor& neighbours) {
    const int64_t k = weight.size(0), cin = weight.size(1), cout = weight.size(2);
    const auto x = features.contiguous();
    const auto w = weight.contiguous();
    ctx->save_for_backward({x, w, neighbours});
    return sparse_conv_gather_free(x, w.reshape({k * cin, cout}), torch::Tensor(), false, neighbours);
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &x = saved[0], &w = saved[1], &nb = saved[2];
    const int64_t k = w.size(0), cin = w.size(1), cout = w.size(2);
    const auto gy = grads[0].contiguous();
    torch::Tensor gx, gw;
    if (ctx->needs_input_grad(0)) {
      // grad_x_i = sum over k of W_k gy_o for the o reading i at k: the same pass over the inverse rulebook.
      const auto wt = w.transpose(1, 2).contiguous().reshape({k * cout, cin});  // (K * Cout, Cin)
      gx = sparse_conv_gather_free(gy, wt, torch::Tensor(), false, inverse_neighbours(nb, x.size(0)));
    }
    if (ctx->needs_input_grad(1))
      gw = x.scalar_type() == torch::kFloat64 ? sparse_conv_weight_grad<double>(x, gy, nb)
                                              : sparse_conv_weight_grad<float>(x, gy, nb);
    return {gx, gw, torch::Tensor()};
  }
};

// ---- Voxel RoI pooling ----

// The neighbours a grid point found: roi_grid_query fills its slots from the first.
VOXELD_INLINE_BODY int64_t neighbours_found(const int64_t* rows, int64_t m) {
  int64_t n = 0;
  while (n < m && rows[n] >= 0) ++n;
  return n;
}

// The point MLP's first layer of one neighbour before its ReLU, C = 16 * B: p1 = A_row + W_rel rel. The forward
// and the backward pass both compute it here, so the backward's ReLU mask is the forward's.
template <typename T, int B>
VOXELD_INLINE_BODY void first_layer(const T* a_row, const T* rel_t, const T* r, typename simd::Lanes<T>::Values* p1) {
  constexpr int64_t c = 16 * B;
  for (int b = 0; b < B; ++b)
    p1[b] = load16(a_row + 16 * b) + load16(rel_t + 16 * b) * r[0] + load16(rel_t + c + 16 * b) * r[1] +
            load16(rel_t + 2 * c + 16 * b) * r[2];
}

// Grid points [first, last): out (C) = max(0, max over neighbours of h2), and for each channel the neighbour that
// set it first (kNoNeighbour where the max is 0: no neighbour, or none with h2 > 0). Neighbours go four at a time,
// sharing each W2 row's loads, their four accumulations independent chains; a short group repeats its last
// neighbour, which cannot beat itself.
template <typename T, int B>
VOXELD_INLINE_BODY void pool_forward_blocks(int64_t first, int64_t last, int64_t m, const int64_t* rows, const T* rel,
                                            const T* a, const T* rel_t, const T* w2t, const T* b2, T* out,
                                            uint8_t* arg) {
  using Values = typename simd::Lanes<T>::Values;
  using Mask = typename simd::Lanes<T>::Mask;
  constexpr int64_t c = 16 * B;
  const Values zero = {};
  for (int64_t g = first; g < last; ++g) {
    const int64_t n = neighbours_found(rows + g * m, m);
    Values best[B], h1[4][B], h2[4][B];
    Mask won[B];
    for (int b = 0; b < B; ++b) best[b] = zero, won[b] = splat16<Mask>(kNoNeighbour);
    for (int64_t group = 0; group < n; group += 4) {
      const int64_t count = std::min<int64_t>(4, n - group);
      for (int64_t q = 0; q < 4; ++q) {
        const int64_t e = g * m + group + std::min(q, count - 1);
        first_layer<T, B>(a + rows[e] * c, rel_t, rel + 3 * e, h1[q]);
        for (int b = 0; b < B; ++b) h1[q][b] = max16(zero, h1[q][b]), h2[q][b] = load16(b2 + 16 * b);
      }
      for (int64_t j = 0; j < c; ++j) {
        Values w[B];
        for (int b = 0; b < B; ++b) w[b] = load16(w2t + j * c + 16 * b);
        for (int64_t q = 0; q < 4; ++q) {
          const T x = h1[q][j / 16][j % 16];
          for (int b = 0; b < B; ++b) h2[q][b] += w[b] * x;
        }
      }
      for (int64_t q = 0; q < count; ++q) {
        const Mask index = splat16<Mask>(static_cast<int32_t>(group + q));
        for (int b = 0; b < B; ++b) {
          const Mask wins = h2[q][b] > best[b];
          best[b] = select16(wins, h2[q][b], best[b]);
          won[b] = select16(wins, index, won[b]);
        }
      }
    }
    for (int b = 0; b < B; ++b) {
      store16(out + g * c + 16 * b, best[b]);
      for (int k = 0; k < 16; ++k) arg[g * c + 16 * b + k] = static_cast<uint8_t>(won[b][k]);
    }
  }
}

VOXELD_VECTOR_CLONES
void pool_forward(int64_t c, int64_t first, int64_t last, int64_t m, const int64_t* rows, const float* rel,
                  const float* a, const float* rel_t, const float* w2t, const float* b2, float* out, uint8_t* arg) {
  if (c == 16) return pool_forward_blocks<float, 1>(first, last, m, rows, rel, a, rel_t, w2t, b2, out, arg);
  pool_forward_blocks<float, 2>(first, last, m, rows, rel, a, rel_t, w2t, b2, out, arg);
}
// Float64 only checks the training path against the reference: not cloned.
void pool_forward(int64_t c, int64_t first, int64_t last, int64_t m, const int64_t* rows, const double* rel,
                  const double* a, const double* rel_t, const double* w2t, const double* b2, double* out,
                  uint8_t* arg) {
  if (c == 16) return pool_forward_blocks<double, 1>(first, last, m, rows, rel, a, rel_t, w2t, b2, out, arg);
  pool_forward_blocks<double, 2>(first, last, m, rows, rel, a, rel_t, w2t, b2, out, arg);
}

// Accumulators of one thread's backward pass: grad_A (N, C) and the layers' gradients (W_rel's as (3, C)).
template <typename T>
struct PoolGrads {
  std::vector<T> voxel_part;  // (N, C)
  BlockedSum<T> rel_weight_t, weight2, bias2;
  PoolGrads(int64_t n, int64_t c)
      : voxel_part(static_cast<size_t>(n * c), T{0}),
        rel_weight_t(static_cast<size_t>(3 * c)),
        weight2(static_cast<size_t>(c * c)),
        bias2(static_cast<size_t>(c)) {}
  void flush() { rel_weight_t.flush(), weight2.flush(), bias2.flush(); }
};

// The backward pass of grid points [first, last): each output channel's gradient goes to the neighbour that won it
// (the max's); each such neighbour's MLP is recomputed and its layers' gradients accumulated. w2 (C out, C in).
template <typename T, int B>
VOXELD_INLINE_BODY void pool_backward_blocks(int64_t first, int64_t last, int64_t m, const int64_t* rows, const T* rel,
                                             const T* a, const T* rel_t, const T* w2, const uint8_t* arg, const T* go,
                                             T* g_a, T* g_rel_t, T* g_w2, T* g_b2) {
  using Values = typename simd::Lanes<T>::Values;
  constexpr int64_t c = 16 * B;
  const Values zero = {};
  Values p1[B], gp1[B];
  T gh2[c];
  for (int64_t g = first; g < last; ++g) {
    uint64_t used = 0;  // bit e: neighbour e won a channel with a gradient (m <= 64)
    for (int64_t k = 0; k < c; ++k)
      if (arg[g * c + k] != kNoNeighbour && go[g * c + k] != T{0}) used |= uint64_t{1} << arg[g * c + k];
    while (used != 0) {
      const int e = __builtin_ctzll(used);
      used &= used - 1;
      const int64_t row = rows[g * m + e];
      const T* r = rel + 3 * (g * m + e);
      first_layer<T, B>(a + row * c, rel_t, r, p1);
      Values h1[B];
      for (int b = 0; b < B; ++b) h1[b] = max16(zero, p1[b]), gp1[b] = zero;
      // The channels this neighbour won: their W2 rows and b2 entries, and the gradient back through W2.
      for (int64_t k = 0; k < c; ++k) {
        gh2[k] = arg[g * c + k] == e ? go[g * c + k] : T{0};
        if (gh2[k] == T{0}) continue;
        g_b2[k] += gh2[k];
        for (int b = 0; b < B; ++b) {
          store16(g_w2 + k * c + 16 * b, load16(g_w2 + k * c + 16 * b) + h1[b] * gh2[k]);
          gp1[b] += load16(w2 + k * c + 16 * b) * gh2[k];
        }
      }
      for (int b = 0; b < B; ++b) {
        gp1[b] = select16(p1[b] > zero, gp1[b], zero);
        store16(g_a + row * c + 16 * b, load16(g_a + row * c + 16 * b) + gp1[b]);
        for (int q = 0; q < 3; ++q) store16(g_rel_t + q * c + 16 * b, load16(g_rel_t + q * c + 16 * b) + gp1[b] * r[q]);
      }
    }
  }
}

VOXELD_VECTOR_CLONES
void pool_backward(int64_t c, int64_t first, int64_t last, int64_t m, const int64_t* rows, const float* rel,
                   const float* a, const float* rel_t, const float* w2, const uint8_t* arg, const float* go, float* g_a,
                   float* g_rel_t, float* g_w2, float* g_b2) {
  if (c == 16)
    return pool_backward_blocks<float, 1>(first, last, m, rows, rel, a, rel_t, w2, arg, go, g_a, g_rel_t, g_w2, g_b2);
  pool_backward_blocks<float, 2>(first, last, m, rows, rel, a, rel_t, w2, arg, go, g_a, g_rel_t, g_w2, g_b2);
}
// Float64 only checks the training path against the reference: not cloned.
void pool_backward(int64_t c, int64_t first, int64_t last, int64_t m, const int64_t* rows, const double* rel,
                   const double* a, const double* rel_t, const double* w2, const uint8_t* arg, const double* go,
                   double* g_a, double* g_rel_t, double* g_w2, double* g_b2) {
  if (c == 16)
    return pool_backward_blocks<double, 1>(first, last, m, rows, rel, a, rel_t, w2, arg, go, g_a, g_rel_t, g_w2, g_b2);
  pool_backward_blocks<double, 2>(first, last, m, rows, rel, a, rel_t, w2, arg, go, g_a, g_rel_t, g_w2, g_b2);
}

constexpr int64_t kPointsPerTask = 64;

struct RoiPoolFunction : torch::autograd::Function<RoiPoolFunction> {
  // voxel_part (N, C), rel_weight (C, 3), weight2 (C, C), bias2 (C), rows (G, M) int64, rel (G, M, 3) -> (G, C)
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& voxel_part, const torch::Tensor& rel_weight,
                               const torch::Tensor& weight2, const torch::Tensor& bias2, const torch::Tensor& rows,
                               const torch::Tensor& rel) {
    RECORD_FUNCTION("voxeld::roi_pool_train_forward", c10::ArrayRef<c10::IValue>{});
    const int64_t c = voxel_part.size(1), g = rows.size(0), m = rows.size(1);
    const auto a = voxel_part.contiguous();
    const auto rel_t = rel_weight.t().contiguous();  // (3, C)
    const auto w2t = weight2.t().contiguous();       // (C in, C out)
    const auto b2 = bias2.contiguous();
    const auto r = rows.contiguous();
    const auto q = rel.contiguous();
    auto out = torch::empty({g, c}, a.options());
    auto arg = torch::empty({g, c}, torch::kUInt8);
    with_element_type(a, [&](auto zero) {
      using scalar_t = decltype(zero);
      const int64_t* rp = r.data_ptr<int64_t>();
      const scalar_t* qp = q.data_ptr<scalar_t>();
      const scalar_t *ap = a.data_ptr<scalar_t>(), *tp = rel_t.data_ptr<scalar_t>(), *wp = w2t.data_ptr<scalar_t>();
      const scalar_t* bp = b2.data_ptr<scalar_t>();
      scalar_t* op = out.data_ptr<scalar_t>();
      uint8_t* argp = arg.data_ptr<uint8_t>();
#pragma omp parallel for schedule(dynamic, 1)
      for (int64_t first = 0; first < g; first += kPointsPerTask)
        pool_forward(c, first, std::min(g, first + kPointsPerTask), m, rp, qp, ap, tp, wp, bp, op, argp);
    });
    ctx->save_for_backward({a, rel_t, weight2.contiguous(), r, q, arg});
    return out;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor &a = saved[0], &rel_t = saved[1], &w2 = saved[2], &rows = saved[3], &rel = saved[4],
                        &arg = saved[5];
    const int64_t n = a.size(0), c = a.size(1), g = rows.size(0), m = rows.size(1);
    const auto go = grads[0].contiguous();
    variable_list result;
    with_element_type(a, [&](auto zero) {
      using scalar_t = decltype(zero);
      std::vector<PoolGrads<scalar_t>> parts;
      const int threads = omp_get_max_threads();
      for (int t = 0; t < threads; ++t) parts.emplace_back(n, c);
      const int64_t* rp = rows.data_ptr<int64_t>();
      const scalar_t *qp = rel.data_ptr<scalar_t>(), *ap = a.data_ptr<scalar_t>(), *tp = rel_t.data_ptr<scalar_t>();
      const scalar_t* wp = w2.data_ptr<scalar_t>();
      const scalar_t* gp = go.data_ptr<scalar_t>();
      const uint8_t* argp = arg.data_ptr<uint8_t>();
#pragma omp parallel
      {
        PoolGrads<scalar_t>& mine = parts[static_cast<size_t>(omp_get_thread_num())];
        // Tasks dealt round-robin, not taken as threads free up: each thread then sums the same tasks in the same
        // order every step, so a run's gradients (and its training) repeat exactly at a given thread count.
#pragma omp for schedule(static, 1)
        for (int64_t first = 0; first < g; first += kPointsPerTask) {
          pool_backward(c, first, std::min(g, first + kPointsPerTask), m, rp, qp, ap, tp, wp, argp, gp,
                        mine.voxel_part.data(), mine.rel_weight_t.block.data(), mine.weight2.block.data(),
                        mine.bias2.block.data());
          mine.flush();
        }
      }
      auto g_a = torch::zeros({n, c}, a.options());
      scalar_t* gap = g_a.data_ptr<scalar_t>();
      for (const PoolGrads<scalar_t>& p : parts)
        for (int64_t i = 0; i < n * c; ++i) gap[i] += p.voxel_part[static_cast<size_t>(i)];
      std::vector<BlockedSum<scalar_t>> rel_parts, w2_parts, b2_parts;
      for (const PoolGrads<scalar_t>& p : parts) {
        rel_parts.push_back(p.rel_weight_t), w2_parts.push_back(p.weight2), b2_parts.push_back(p.bias2);
      }
      result = {g_a,
                sum_of(rel_parts, {3, c}).t().contiguous(),
                sum_of(w2_parts, {c, c}),
                sum_of(b2_parts, {c}),
                torch::Tensor(),
                torch::Tensor()};
    });
    return result;
  }
};

struct VoxelMaxFunction : torch::autograd::Function<VoxelMaxFunction> {
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& h, const torch::Tensor& voxel_of,
                               int64_t voxels) {
    const auto x = h.contiguous();
    const auto index = voxel_of.contiguous();
    const int64_t p = x.size(0), c = x.size(1);
    auto out = torch::zeros({voxels, c}, x.options());
    auto arg = torch::full({voxels, c}, -1, torch::kInt64);
    with_element_type(x, [&](auto zero) {
      using scalar_t = decltype(zero);
      const scalar_t* xp = x.data_ptr<scalar_t>();
      const int64_t* vp = index.data_ptr<int64_t>();
      scalar_t* op = out.data_ptr<scalar_t>();
      int64_t* ap = arg.data_ptr<int64_t>();
      for (int64_t i = 0; i < p; ++i) {
        const int64_t v = vp[i];
        if (v < 0 || v >= voxels) throw invalid_input("voxel_max_train: a point's voxel is out of range");
        for (int64_t k = 0; k < c; ++k)
          if (xp[i * c + k] > op[v * c + k]) op[v * c + k] = xp[i * c + k], ap[v * c + k] = i;
      }
    });
    ctx->save_for_backward({arg});
    ctx->saved_data["points"] = p;
    return out;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto arg = ctx->get_saved_variables()[0];
    const int64_t p = ctx->saved_data["points"].toInt(), v = arg.size(0), c = arg.size(1);
    const auto go = grads[0].contiguous();
    auto gh = torch::zeros({p, c}, go.options());
    with_element_type(go, [&](auto zero) {
      using scalar_t = decltype(zero);
      const int64_t* ap = arg.data_ptr<int64_t>();
      const scalar_t* gp = go.data_ptr<scalar_t>();
      scalar_t* hp = gh.data_ptr<scalar_t>();
      for (int64_t i = 0; i < v * c; ++i)
        if (ap[i] >= 0) hp[ap[i] * c + i % c] += gp[i];
    });
    return {gh, torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor voxel_max_train(const torch::Tensor& h, const torch::Tensor& voxel_of, int64_t voxels) {
  if (!train_kernels_support(h) || h.dim() != 2)
    throw invalid_input("voxel_max_train: needs (P, C) float32 or float64 on the CPU");
  return VoxelMaxFunction::apply(h, voxel_of, voxels);
}

bool train_kernels_support(const torch::Tensor& t) {
  return t.defined() && t.device().is_cpu() &&
         (t.scalar_type() == torch::kFloat32 || t.scalar_type() == torch::kFloat64);
}

torch::Tensor inverse_neighbours(const torch::Tensor& neighbours, int64_t num_inputs) {
  RECORD_FUNCTION("voxeld::inverse_neighbours", c10::ArrayRef<c10::IValue>{});
  const auto nb = neighbours.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t m = nb.size(0), k = nb.size(1);
  auto inverse = torch::full({num_inputs, k}, -1, torch::kInt64);
  const int64_t* p = nb.data_ptr<int64_t>();
  int64_t* q = inverse.data_ptr<int64_t>();
  // A kernel offset a task: each writes its own column, so the check for a row read twice stays exact.
  bool valid = true;
#pragma omp parallel for schedule(dynamic, 1) reduction(&& : valid)
  for (int64_t j = 0; j < k; ++j) {
    for (int64_t o = 0; o < m; ++o) {
      const int64_t i = p[o * k + j];
      if (i < 0) continue;
      if (i >= num_inputs || q[i * k + j] >= 0) {
        valid = false;
        break;
      }
      q[i * k + j] = o;
    }
  }
  if (!valid) throw invalid_input("inverse_neighbours: an input row read twice at one kernel offset, or out of range");
  return inverse;
}

torch::Tensor sparse_conv_train(const torch::Tensor& features, const torch::Tensor& weight, const Rulebook& rulebook) {
  const bool fits = train_kernels_support(features) && weight.scalar_type() == features.scalar_type() &&
                    weight.device().is_cpu() && weight.size(1) <= kMaxWidth && weight.size(2) <= kMaxWidth &&
                    weight.size(0) == rulebook.neighbours.size(1) && weight.size(1) == features.size(1);
  if (!fits) return sparse_conv(features, weight, rulebook);
  return SparseConvFunction::apply(features, weight, rulebook.neighbours.contiguous());
}

bool roi_pool_train_supports(int64_t mlp_width, int64_t max_neighbours) {
  return (mlp_width == 16 || mlp_width == 32) && max_neighbours <= 64;
}

torch::Tensor roi_pool_train(const torch::Tensor& voxel_part, const torch::Tensor& rel_weight,
                             const torch::Tensor& weight2, const torch::Tensor& bias2, const RoiPoolQuery& query) {
  const int64_t c = voxel_part.size(1);
  if (!roi_pool_train_supports(c, query.neighbour_rows.size(1)) || rel_weight.size(0) != c || rel_weight.size(1) != 3 ||
      weight2.size(0) != c || weight2.size(1) != c || bias2.numel() != c)
    throw invalid_input("roi_pool_train: the MLP's shapes are not (C, 3), (C, C), (C) with C 16 or 32");
  return RoiPoolFunction::apply(voxel_part, rel_weight, weight2, bias2, query.neighbour_rows.contiguous(),
                                query.relative.to(voxel_part.scalar_type()).contiguous());
}

}  // namespace voxeld::net
