#include "net/sparse_ops.h"

#include <ATen/record_function.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <unordered_map>

#include "common/error.h"
#include "net/simd.h"

namespace voxeld::net {

namespace {

// Keys of (batch, z, y, x) in a grid of the given shape; one int64 each.
struct SiteKey {
  Int3 shape;
  int64_t operator()(int64_t b, int64_t z, int64_t y, int64_t x) const {
    return ((b * shape[0] + z) * shape[1] + y) * shape[2] + x;
  }
};

// Row of each active site: a dense table over the grid where it is small enough (one int32 a cell: direct
// lookups, the common case for voxel grids), a hash map beyond that.
class SiteIndex {
 public:
  SiteIndex(const torch::Tensor& indices, const SiteKey& key, int64_t batch_size) : key_(key) {
    const auto idx = indices.to(torch::kCPU, torch::kInt64).contiguous();
    const int64_t* p = idx.data_ptr<int64_t>();
    const int64_t cells = batch_size * key.shape[0] * key.shape[1] * key.shape[2];
    dense_ = cells <= kDenseLimit;
    if (dense_)
      table_.assign(static_cast<size_t>(cells), -1);
    else
      map_.reserve(static_cast<size_t>(idx.size(0)) * 2);
    for (int64_t i = 0; i < idx.size(0); ++i) {
      const int64_t k = key(p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]);
      bool fresh;
      if (dense_) {
        if (k < 0 || k >= cells) throw invalid_input("sparse volume: a site lies outside the grid");
        fresh = table_[static_cast<size_t>(k)] < 0;
        table_[static_cast<size_t>(k)] = static_cast<int32_t>(i);
      } else {
        fresh = map_.emplace(k, i).second;
      }
      if (!fresh) throw invalid_input("sparse volume: site listed twice");
    }
  }
  int64_t find(int64_t b, int64_t z, int64_t y, int64_t x) const {
    const int64_t k = key_(b, z, y, x);
    if (dense_) return table_[static_cast<size_t>(k)];
    const auto it = map_.find(k);
    return it == map_.end() ? -1 : it->second;
  }

 private:
  static constexpr int64_t kDenseLimit = 64LL << 20;  // cells; 256 MiB of table at most
  SiteKey key_;
  bool dense_ = false;
  std::vector<int32_t> table_;
  std::unordered_map<int64_t, int64_t> map_;
};

int64_t batch_size_of(const torch::Tensor& indices) {
  return indices.size(0) == 0 ? 1 : indices.select(1, 0).max().item<int64_t>() + 1;
}

torch::Tensor rows_tensor(const std::vector<int64_t>& v) {
  return torch::from_blob(const_cast<int64_t*>(v.data()), {static_cast<int64_t>(v.size())}, torch::kInt64).clone();
}

}  // namespace

Rulebook submanifold_rulebook(const torch::Tensor& indices, const Int3& shape, const Int3& kernel) {
  RECORD_FUNCTION("voxeld::submanifold_rulebook", c10::ArrayRef<c10::IValue>{});
  for (int64_t k : kernel)
    if (k % 2 == 0) throw invalid_input("submanifold convolution needs odd kernel sides");
  const SiteKey key{shape};
  const auto idx = indices.to(torch::kCPU, torch::kInt64).contiguous();
  const SiteIndex sites(idx, key, batch_size_of(idx));
  const int64_t* p = idx.data_ptr<int64_t>();
  const int64_t n = idx.size(0);
  const int64_t offsets = kernel[0] * kernel[1] * kernel[2];
  std::vector<Int3> delta;  // output o reads input o + (d - k/2): as a centred dense Conv3d with padding k/2
  for (int64_t dz = 0; dz < kernel[0]; ++dz)
    for (int64_t dy = 0; dy < kernel[1]; ++dy)
      for (int64_t dx = 0; dx < kernel[2]; ++dx)
        delta.push_back({dz - kernel[0] / 2, dy - kernel[1] / 2, dx - kernel[2] / 2});
  auto neighbours = torch::empty({n, offsets}, torch::kInt64);
  int64_t* table = neighbours.data_ptr<int64_t>();
#pragma omp parallel for schedule(static)
  for (int64_t o = 0; o < n; ++o) {
    for (int64_t k = 0; k < offsets; ++k) {
      const Int3& d = delta[static_cast<size_t>(k)];
      const int64_t z = p[4 * o + 1] + d[0], y = p[4 * o + 2] + d[1], x = p[4 * o + 3] + d[2];
      const bool inside = z >= 0 && y >= 0 && x >= 0 && z < shape[0] && y < shape[1] && x < shape[2];
      table[o * offsets + k] = inside ? sites.find(p[4 * o], z, y, x) : -1;
    }
  }
  Rulebook rb;
  rb.out_indices = idx;
  rb.out_shape = shape;
  rb.num_out = n;
  rb.neighbours = neighbours;
  return rb;
}

Rulebook strided_rulebook(const torch::Tensor& indices, const Int3& shape, const Int3& kernel, const Int3& stride,
                          const Int3& padding) {
  RECORD_FUNCTION("voxeld::strided_rulebook", c10::ArrayRef<c10::IValue>{});
  Int3 out_shape;
  for (int a = 0; a < 3; ++a) {
    out_shape[a] = (shape[a] + 2 * padding[a] - kernel[a]) / stride[a] + 1;
    if (out_shape[a] <= 0) throw invalid_input("strided sparse convolution: the kernel does not fit the grid");
  }
  const SiteKey out_key{out_shape};
  const auto idx = indices.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t* p = idx.data_ptr<int64_t>();
  const int64_t n = idx.size(0);
  const int64_t offsets = kernel[0] * kernel[1] * kernel[2];
  std::vector<int64_t> table;  // (M, K) row-major, grown a row per new output site
  // Output rows by output cell: a dense table where the grid is small enough, else a hash map.
  const int64_t out_cells = batch_size_of(idx) * out_shape[0] * out_shape[1] * out_shape[2];
  const bool dense = out_cells <= (64LL << 20);
  std::vector<int32_t> out_table(dense ? static_cast<size_t>(out_cells) : 0, -1);
  std::unordered_map<int64_t, int64_t> out_map;
  std::vector<int64_t> out_sites;  // flattened [b, z, y, x]
  auto out_row = [&](int64_t b, const Int3& o) {
    const int64_t key = out_key(b, o[0], o[1], o[2]);
    const int64_t next = static_cast<int64_t>(out_sites.size() / 4);
    int64_t row;
    if (dense) {
      int32_t& slot = out_table[static_cast<size_t>(key)];
      if (slot < 0) slot = static_cast<int32_t>(next);
      row = slot;
    } else {
      row = out_map.emplace(key, next).first->second;
    }
    if (row == next) {
      out_sites.insert(out_sites.end(), {b, o[0], o[1], o[2]});
      table.insert(table.end(), static_cast<size_t>(offsets), -1);
    }
    return row;
  };
  for (int64_t i = 0; i < n; ++i) {
    const int64_t b = p[4 * i];
    const Int3 site{p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]};
    int64_t k = 0;
    for (int64_t dz = 0; dz < kernel[0]; ++dz) {
      for (int64_t dy = 0; dy < kernel[1]; ++dy) {
        for (int64_t dx = 0; dx < kernel[2]; ++dx, ++k) {
          // i = o * s - pad + d  =>  o = (i + pad - d) / s, when it divides and lies in the output grid.
          const Int3 d{dz, dy, dx};
          Int3 o;
          bool ok = true;
          for (int a = 0; a < 3 && ok; ++a) {
            const int64_t num = site[a] + padding[a] - d[a];
            ok = num >= 0 && num % stride[a] == 0 && num / stride[a] < out_shape[a];
            o[a] = ok ? num / stride[a] : 0;
          }
          if (!ok) continue;
          table[static_cast<size_t>(out_row(b, o) * offsets + k)] = i;
        }
      }
    }
  }
  Rulebook rb;
  rb.num_out = static_cast<int64_t>(out_sites.size() / 4);
  rb.out_indices = rows_tensor(out_sites).reshape({rb.num_out, 4});
  rb.out_shape = out_shape;
  rb.neighbours = rows_tensor(table).reshape({rb.num_out, offsets});
  return rb;
}

torch::Tensor sparse_conv(const torch::Tensor& features, const torch::Tensor& weight, const Rulebook& rb) {
  const int64_t k = rb.neighbours.size(1), cin = features.size(1);
  if (weight.size(0) != k || weight.size(1) != cin)
    throw invalid_input("sparse_conv: the weight's kernel size or input channels do not match");
  // Missing neighbours read an appended zero row; gather (M, K * Cin), one GEMM with (K * Cin, Cout).
  const auto padded = torch::cat({features, torch::zeros({1, cin}, features.options())}, 0);
  const int64_t zero_row = features.size(0);
  const auto rows = rb.neighbours.masked_fill(rb.neighbours.lt(0), zero_row).to(features.device());
  const auto gathered = padded.index_select(0, rows.reshape({-1})).reshape({rb.num_out, k * cin});
  return gathered.mm(weight.reshape({k * cin, weight.size(2)}));
}

torch::Tensor sparse_weight_from_dense(const torch::Tensor& dense) {
  // (Cout, Cin, kz, ky, kx) -> (kz, ky, kx, Cin, Cout) -> (K, Cin, Cout)
  return dense.permute({2, 3, 4, 1, 0}).reshape({-1, dense.size(1), dense.size(0)}).contiguous();
}

torch::Tensor to_dense(const SparseVolume& v) {
  const int64_t c = v.features.size(1);
  const auto idx = v.indices.to(torch::kCPU, torch::kInt64);
  const auto flat = ((idx.select(1, 0) * v.shape[0] + idx.select(1, 1)) * v.shape[1] + idx.select(1, 2)) * v.shape[2] +
                    idx.select(1, 3);
  torch::Tensor dense = torch::zeros({v.batch_size * v.shape[0] * v.shape[1] * v.shape[2], c}, v.features.options());
  dense = dense.index_copy(0, flat.to(v.features.device()), v.features);
  return dense.reshape({v.batch_size, v.shape[0], v.shape[1], v.shape[2], c}).permute({0, 4, 1, 2, 3});
}

namespace {

// Neighbour offsets by increasing Manhattan distance, so the nearest are taken when there are too many.
std::vector<Int3> query_offsets(int64_t range) {
  std::vector<Int3> offsets;
  for (int64_t dist = 0; dist <= range; ++dist)
    for (int64_t dz = -dist; dz <= dist; ++dz)
      for (int64_t dy = -dist; dy <= dist; ++dy)
        for (int64_t dx = -dist; dx <= dist; ++dx)
          if (std::abs(dz) + std::abs(dy) + std::abs(dx) == dist) offsets.push_back({dz, dy, dx});
  return offsets;
}

// The grid points of RoIs and their neighbours, as both the autograd and the fused pooling read them. A grid
// point's neighbours depend only on the voxel cell it lies in (the offsets are tried in a fixed order around that
// cell); only the relative positions depend on the point itself.
struct GridNeighbours {
  const SparseVolume& volume;
  const RoiPoolParams& params;
  SiteIndex sites;
  std::vector<Int3> offsets;
  GridNeighbours(const SparseVolume& v, const RoiPoolParams& p)
      : volume(v),
        params(p),
        sites(v.indices, SiteKey{v.shape}, std::max(v.batch_size, batch_size_of(v.indices))),
        offsets(query_offsets(p.query_range)) {}

  struct GridPoint {
    double x, y, z;      // LiDAR frame
    int64_t vz, vy, vx;  // the voxel cell it lies in (may be outside the grid)
  };
  // Grid point (gz, gy, gx) of box b (7 values): its centre in the box frame, rotated by the heading.
  GridPoint point(const double* b, int64_t gz, int64_t gy, int64_t gx) const {
    const int64_t g = params.grid;
    const double c = std::cos(b[6]), s = std::sin(b[6]);
    const double lx = ((gx + 0.5) / g - 0.5) * b[3], ly = ((gy + 0.5) / g - 0.5) * b[4];
    const double lz = ((gz + 0.5) / g - 0.5) * b[5];
    GridPoint p{b[0] + c * lx - s * ly, b[1] + s * lx + c * ly, b[2] + lz, 0, 0, 0};
    const auto& vs = params.voxel_size;
    const auto& origin = params.origin;
    p.vx = static_cast<int64_t>(std::floor((p.x - origin[0]) / vs[0]));
    p.vy = static_cast<int64_t>(std::floor((p.y - origin[1]) / vs[1]));
    p.vz = static_cast<int64_t>(std::floor((p.z - origin[2]) / vs[2]));
    return p;
  }
  // visit(k, row, offset) for the k-th non-empty voxel around cell (vz, vy, vx) of frame bi, offset indexing
  // `offsets`, up to max_neighbours; returns how many were found.
  template <class Visit>
  int64_t search(int64_t bi, int64_t vz, int64_t vy, int64_t vx, Visit&& visit_neighbour) const {
    if (bi < 0 || bi >= std::max(volume.batch_size, int64_t{1})) return 0;
    int64_t found = 0;
    for (size_t k = 0; k < offsets.size() && found < params.max_neighbours; ++k) {
      const Int3& o = offsets[k];
      const int64_t z = vz + o[0], y = vy + o[1], x = vx + o[2];
      if (z < 0 || y < 0 || x < 0 || z >= volume.shape[0] || y >= volume.shape[1] || x >= volume.shape[2]) continue;
      const int64_t row = sites.find(bi, z, y, x);
      if (row < 0) continue;
      visit_neighbour(found, row, k);
      ++found;
    }
    return found;
  }
  // The centre of voxel (z, y, x) minus the point, metres.
  void relative(const GridPoint& p, int64_t z, int64_t y, int64_t x, float* out) const {
    const auto& vs = params.voxel_size;
    const auto& origin = params.origin;
    out[0] = static_cast<float>(origin[0] + (x + 0.5) * vs[0] - p.x);
    out[1] = static_cast<float>(origin[1] + (y + 0.5) * vs[1] - p.y);
    out[2] = static_cast<float>(origin[2] + (z + 0.5) * vs[2] - p.z);
  }
};

// Distinct non-negative int64 keys numbered 0, 1, ... in order of first insertion (open addressing). Not
// std::unordered_map: with it the RoI head took 9.5-10.9 ms a real-mix frame against 8.0-8.2 (BM_RealMix, 2
// threads): a node allocated for each of the ~65k grid points a frame.
class KeyNumbers {
 public:
  explicit KeyNumbers(size_t capacity) {
    size_t size = 16;
    while (size < 2 * capacity) size *= 2;
    slots_.assign(size, {-1, -1});
    mask_ = size - 1;
  }
  // The key's number, and whether it is new.
  std::pair<int64_t, bool> insert(int64_t key) {
    size_t i = static_cast<size_t>(static_cast<uint64_t>(key) * 0x9E3779B97F4A7C15ULL >> 20) & mask_;
    while (slots_[i].first >= 0 && slots_[i].first != key) i = (i + 1) & mask_;
    if (slots_[i].first == key) return {slots_[i].second, false};
    slots_[i] = {key, count_};
    return {count_++, true};
  }
  int64_t size() const { return count_; }

 private:
  std::vector<std::pair<int64_t, int64_t>> slots_;
  size_t mask_ = 0;
  int64_t count_ = 0;
};

// The neighbours of every grid point of R RoIs, searched once a distinct voxel cell: overlapping RoIs and coarse
// levels put many grid points in one cell, and a point's neighbours depend only on its cell.
struct CellSearch {
  using GridPoint = GridNeighbours::GridPoint;
  const GridNeighbours& neighbours;
  int64_t max_neighbours = 0;
  std::vector<GridPoint> where;  // (G) each grid point
  std::vector<int64_t> cell_of;  // (G) its cell's number, -1 beyond the query range of the grid
  std::vector<int64_t> found;    // (cells) neighbours found
  std::vector<int64_t> rows;     // (cells, M) their voxel rows
  std::vector<int32_t> offset;   // (cells, M) their indices in GridNeighbours::offsets

  CellSearch(const GridNeighbours& grid_neighbours, const double* boxes, const int64_t* batch, int64_t r)
      : neighbours(grid_neighbours), max_neighbours(grid_neighbours.params.max_neighbours) {
    const RoiPoolParams& params = neighbours.params;
    const int64_t g = params.grid, q = params.query_range, per_roi = g * g * g;
    const int64_t n = r * per_roi, m = max_neighbours;
    const Int3& shape = neighbours.volume.shape;
    const int64_t frames = std::max(neighbours.volume.batch_size, int64_t{1});
    // 1. Each grid point and its cell, keyed over the grid padded by the query range (-1: no voxel in range).
    where.resize(static_cast<size_t>(n));
    std::vector<int64_t> key(static_cast<size_t>(n));
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < r; ++i) {
      for (int64_t j = 0; j < per_roi; ++j) {
        const GridPoint p = neighbours.point(boxes + 7 * i, j / (g * g), j / g % g, j % g);
        const bool near = batch[i] >= 0 && batch[i] < frames && p.vz >= -q && p.vy >= -q && p.vx >= -q &&
                          p.vz < shape[0] + q && p.vy < shape[1] + q && p.vx < shape[2] + q;
        where[static_cast<size_t>(i * per_roi + j)] = p;
        key[static_cast<size_t>(i * per_roi + j)] =
            near ? ((batch[i] * (shape[0] + 2 * q) + p.vz + q) * (shape[1] + 2 * q) + p.vy + q) * (shape[2] + 2 * q) +
                       p.vx + q
                 : -1;
      }
    }
    // 2. The distinct cells.
    KeyNumbers numbers(static_cast<size_t>(n));
    cell_of.assign(static_cast<size_t>(n), -1);
    std::vector<int64_t> first_point;
    for (int64_t p = 0; p < n; ++p) {
      if (key[static_cast<size_t>(p)] < 0) continue;
      const auto [number, fresh] = numbers.insert(key[static_cast<size_t>(p)]);
      cell_of[static_cast<size_t>(p)] = number;
      if (fresh) first_point.push_back(p);
    }
    // 3. One neighbour search a cell: the voxel rows and their offsets.
    const int64_t cells = numbers.size();
    found.resize(static_cast<size_t>(cells)), rows.resize(static_cast<size_t>(cells * m));
    offset.resize(static_cast<size_t>(cells * m));
#pragma omp parallel for schedule(dynamic, 32)
    for (int64_t u = 0; u < cells; ++u) {
      const int64_t p = first_point[static_cast<size_t>(u)];
      const GridPoint& at = where[static_cast<size_t>(p)];
      found[static_cast<size_t>(u)] =
          neighbours.search(batch[p / per_roi], at.vz, at.vy, at.vx, [&](int64_t k, int64_t row, size_t off) {
            rows[static_cast<size_t>(u * m + k)] = row;
            offset[static_cast<size_t>(u * m + k)] = static_cast<int32_t>(off);
          });
    }
  }
  // Grid point p's neighbours: how many, their rows (null where none) and their positions relative to the point
  // written to rel (3 a neighbour).
  int64_t neighbours_of(int64_t p, const int64_t*& neighbour_rows, float* rel) const {
    const int64_t u = cell_of[static_cast<size_t>(p)];
    const int64_t count = u < 0 ? 0 : found[static_cast<size_t>(u)];
    const GridPoint& at = where[static_cast<size_t>(p)];
    for (int64_t k = 0; k < count; ++k) {
      const Int3& d = neighbours.offsets[static_cast<size_t>(offset[static_cast<size_t>(u * max_neighbours + k)])];
      neighbours.relative(at, at.vz + d[0], at.vy + d[1], at.vx + d[2], rel + 3 * k);
    }
    neighbour_rows = u < 0 ? nullptr : rows.data() + u * max_neighbours;
    return count;
  }
};

}  // namespace

RoiPoolQuery roi_grid_query(const SparseVolume& volume, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                            const RoiPoolParams& params) {
  RECORD_FUNCTION("voxeld::roi_grid_query", c10::ArrayRef<c10::IValue>{});
  const GridNeighbours neighbours(volume, params);
  const auto boxes = rois.to(torch::kCPU, torch::kDouble).contiguous();
  const auto batch = roi_batch.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t r = boxes.size(0), per_roi = params.grid * params.grid * params.grid, m = params.max_neighbours;
  const CellSearch search(neighbours, boxes.data_ptr<double>(), batch.data_ptr<int64_t>(), r);
  // Every slot written here, in parallel: the tensors are tens of MB in training (256 RoIs of 216 points a level).
  RoiPoolQuery out;
  out.neighbour_rows = torch::empty({r * per_roi, m}, torch::kInt64);
  out.relative = torch::empty({r * per_roi, m, 3}, torch::kFloat32);
  int64_t* rows = out.neighbour_rows.data_ptr<int64_t>();
  float* rel = out.relative.data_ptr<float>();
#pragma omp parallel for schedule(static)
  for (int64_t p = 0; p < r * per_roi; ++p) {
    const int64_t* found_rows = nullptr;
    const int64_t count = search.neighbours_of(p, found_rows, rel + 3 * p * m);
    if (count > 0) std::copy(found_rows, found_rows + count, rows + p * m);
    std::fill(rows + p * m + count, rows + (p + 1) * m, int64_t{-1});
    std::fill(rel + 3 * (p * m + count), rel + 3 * (p + 1) * m, 0.0f);
  }
  return out;
}

namespace {

// One grid point's pooling: its n neighbours (voxel rows, relative positions) through the point MLP, pooled into
// out (c). Both layers end in ReLU, so every output is >= 0 and a max that starts from 0 is the max over the
// neighbours (and 0 where there is none, as the autograd path gives). Neighbours go four at a time, so the
// second layer's four accumulations are independent chains. Cloned for AVX-512 and AVX2 (picked when the
// binary starts) with a portable default: this loop is the RoI head's time.
constexpr int64_t kMaxMlpWidth = 128;
using simd::Floats16;
using simd::load16;
using simd::max16;
using simd::store16;

// Width 16 * B, in blocks of 16.
template <int B>
VOXELD_INLINE_BODY void pool_point_blocks(int64_t n, const int64_t* rows, const float* rel, const float* a,
                                          const float* w1, const float* w2, const float* b2, bool max_pool,
                                          float* out) {
  constexpr int64_t c = 16 * B;
  const Floats16 zero = {};
  Floats16 pooled[B], h1[4][B], h2[4][B];
  for (int b = 0; b < B; ++b) pooled[b] = zero;
  for (int64_t first = 0; first < n; first += 4) {
    const int64_t count = std::min<int64_t>(4, n - first);
    for (int64_t q = 0; q < 4; ++q) {
      // A short group repeats its last neighbour: the max is unchanged and the sum below skips it.
      const int64_t e = first + std::min(q, count - 1);
      const float* av = a + rows[e] * c;
      const float* r = rel + 3 * e;
      for (int b = 0; b < B; ++b) {
        h1[q][b] = max16(zero, load16(av + 16 * b) + load16(w1 + 16 * b) * r[0] + load16(w1 + c + 16 * b) * r[1] +
                                   load16(w1 + 2 * c + 16 * b) * r[2]);
        h2[q][b] = load16(b2 + 16 * b);
      }
    }
    for (int64_t j = 0; j < c; ++j) {
      Floats16 w[B];
      for (int b = 0; b < B; ++b) w[b] = load16(w2 + j * c + 16 * b);
      for (int64_t q = 0; q < 4; ++q) {
        const float x = h1[q][j / 16][j % 16];
        for (int b = 0; b < B; ++b) h2[q][b] += w[b] * x;
      }
    }
    for (int64_t q = 0; q < count; ++q)
      for (int b = 0; b < B; ++b) pooled[b] = max_pool ? max16(pooled[b], h2[q][b]) : pooled[b] + max16(zero, h2[q][b]);
  }
  const float scale = !max_pool && n > 0 ? 1.0f / static_cast<float>(n) : 1.0f;
  for (int b = 0; b < B; ++b) store16(out + 16 * b, max_pool ? pooled[b] : pooled[b] * scale);
}

// Any width up to 128.
VOXELD_INLINE_BODY void pool_point_any(int64_t c, int64_t n, const int64_t* rows, const float* rel, const float* a,
                                       const float* w1, const float* w2, const float* b2, bool max_pool, float* out) {
  float h1[kMaxMlpWidth], h2[kMaxMlpWidth];
  for (int64_t k = 0; k < c; ++k) out[k] = 0.0f;
  for (int64_t e = 0; e < n; ++e) {
    const float* av = a + rows[e] * c;
    const float* r = rel + 3 * e;
    for (int64_t j = 0; j < c; ++j)
      h1[j] = std::max(0.0f, av[j] + w1[j] * r[0] + w1[c + j] * r[1] + w1[2 * c + j] * r[2]);
    for (int64_t k = 0; k < c; ++k) h2[k] = b2[k];
    for (int64_t j = 0; j < c; ++j)
      for (int64_t k = 0; k < c; ++k) h2[k] += w2[j * c + k] * h1[j];
    for (int64_t k = 0; k < c; ++k) out[k] = max_pool ? std::max(out[k], h2[k]) : out[k] + std::max(0.0f, h2[k]);
  }
  if (!max_pool && n > 0)
    for (int64_t k = 0; k < c; ++k) out[k] /= static_cast<float>(n);
}

VOXELD_VECTOR_CLONES
void pool_point(int64_t c, int64_t n, const int64_t* rows, const float* rel, const float* a, const float* w1,
                const float* w2, const float* b2, bool max_pool, float* out) {
  if (c == 16) return pool_point_blocks<1>(n, rows, rel, a, w1, w2, b2, max_pool, out);
  if (c == 32) return pool_point_blocks<2>(n, rows, rel, a, w1, w2, b2, max_pool, out);
  pool_point_any(c, n, rows, rel, a, w1, w2, b2, max_pool, out);
}

// One output site of a sparse convolution: out = relu(bias + sum over its neighbours k of W_k^T x), Cout = 16 * B;
// without the bias where it is null, without the ReLU where relu is false. Four partial sums over the input
// channels keep the FMA chains independent.
template <typename T, int B>
VOXELD_INLINE_BODY void conv_site_blocks(int64_t cin, int64_t kernel, const int64_t* neighbours, const T* x, const T* w,
                                         const T* bias, bool relu, T* out) {
  using Values = typename simd::Lanes<T>::Values;
  constexpr int64_t co = 16 * B;
  const Values zero = {};
  Values acc[4][B];
  for (int q = 0; q < 4; ++q)
    for (int b = 0; b < B; ++b) acc[q][b] = zero;
  for (int64_t k = 0; k < kernel; ++k) {
    const int64_t row = neighbours[k];
    if (row < 0) continue;
    const T* xr = x + row * cin;
    const T* wk = w + k * cin * co;
    int64_t i = 0;
    for (; i + 4 <= cin; i += 4)
      for (int q = 0; q < 4; ++q)
        for (int b = 0; b < B; ++b) acc[q][b] += load16(wk + (i + q) * co + 16 * b) * xr[i + q];
    for (; i < cin; ++i)
      for (int b = 0; b < B; ++b) acc[0][b] += load16(wk + i * co + 16 * b) * xr[i];
  }
  for (int b = 0; b < B; ++b) {
    const Values sum = (acc[0][b] + acc[1][b]) + (acc[2][b] + acc[3][b]);
    const Values v = bias != nullptr ? load16(bias + 16 * b) + sum : sum;
    store16(out + 16 * b, relu ? max16(zero, v) : v);
  }
}

// Any Cout up to 128.
template <typename T>
VOXELD_INLINE_BODY void conv_site_any(int64_t co, int64_t cin, int64_t kernel, const int64_t* neighbours, const T* x,
                                      const T* w, const T* bias, bool relu, T* out) {
  T acc[kMaxMlpWidth];
  for (int64_t j = 0; j < co; ++j) acc[j] = 0;
  for (int64_t k = 0; k < kernel; ++k) {
    const int64_t row = neighbours[k];
    if (row < 0) continue;
    for (int64_t i = 0; i < cin; ++i) {
      const T v = x[row * cin + i];
      const T* wr = w + (k * cin + i) * co;
      for (int64_t j = 0; j < co; ++j) acc[j] += wr[j] * v;
    }
  }
  for (int64_t j = 0; j < co; ++j) {
    const T v = bias != nullptr ? bias[j] + acc[j] : acc[j];
    out[j] = relu ? std::max(T{0}, v) : v;
  }
}

template <typename T>
VOXELD_INLINE_BODY void conv_sites_of(int64_t first, int64_t last, int64_t cout, int64_t cin, int64_t kernel,
                                      const int64_t* neighbours, const T* x, const T* w, const T* bias, bool relu,
                                      T* out) {
  for (int64_t o = first; o < last; ++o) {
    const int64_t* nb = neighbours + o * kernel;
    T* y = out + o * cout;
    if (cout == 16)
      conv_site_blocks<T, 1>(cin, kernel, nb, x, w, bias, relu, y);
    else if (cout == 32)
      conv_site_blocks<T, 2>(cin, kernel, nb, x, w, bias, relu, y);
    else if (cout == 64)
      conv_site_blocks<T, 4>(cin, kernel, nb, x, w, bias, relu, y);
    else
      conv_site_any<T>(cout, cin, kernel, nb, x, w, bias, relu, y);
  }
}

VOXELD_VECTOR_CLONES
void conv_sites(int64_t first, int64_t last, int64_t cout, int64_t cin, int64_t kernel, const int64_t* neighbours,
                const float* x, const float* w, const float* bias, bool relu, float* out) {
  conv_sites_of<float>(first, last, cout, cin, kernel, neighbours, x, w, bias, relu, out);
}
// Float64 only checks the training path against the reference (train_kernels.h): not cloned.
void conv_sites(int64_t first, int64_t last, int64_t cout, int64_t cin, int64_t kernel, const int64_t* neighbours,
                const double* x, const double* w, const double* bias, bool relu, double* out) {
  conv_sites_of<double>(first, last, cout, cin, kernel, neighbours, x, w, bias, relu, out);
}

template <typename T>
void gather_free_sites(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b, bool relu,
                       const torch::Tensor& neighbours, torch::Tensor& out) {
  const int64_t kernel = neighbours.size(1), cin = x.size(1), cout = w.size(1), m = neighbours.size(0);
  const int64_t* nb = neighbours.data_ptr<int64_t>();
  const T* xp = x.data_ptr<T>();
  const T* wp = w.data_ptr<T>();
  const T* bp = b.defined() ? b.data_ptr<T>() : nullptr;
  T* op = out.data_ptr<T>();
  constexpr int64_t kSitesPerTask = 256;
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t first = 0; first < m; first += kSitesPerTask)
    conv_sites(first, std::min(m, first + kSitesPerTask), cout, cin, kernel, nb, xp, wp, bp, relu, op);
}

}  // namespace

torch::Tensor sparse_conv_gather_free(const torch::Tensor& features, const torch::Tensor& weight,
                                      const torch::Tensor& bias, bool relu, const torch::Tensor& table) {
  RECORD_FUNCTION("voxeld::sparse_conv_gather_free", c10::ArrayRef<c10::IValue>{});
  const int64_t kernel = table.size(1), cin = features.size(1), cout = weight.size(1), m = table.size(0);
  if (weight.size(0) != kernel * cin || (bias.defined() && bias.numel() != cout) || cout > kMaxMlpWidth)
    throw invalid_input("sparse_conv_gather_free: the weight does not fit (K * Cin, Cout <= 128) with the bias");
  const auto x = features.contiguous();
  const auto w = weight.contiguous();
  const auto b = bias.defined() ? bias.contiguous() : bias;
  if (w.scalar_type() != x.scalar_type() || (b.defined() && b.scalar_type() != x.scalar_type()))
    throw invalid_input("sparse_conv_gather_free: the features, weight and bias differ in type");
  const auto neighbours = table.contiguous();
  auto out = torch::empty({m, cout}, x.options());
  if (x.scalar_type() == torch::kFloat64)
    gather_free_sites<double>(x, w, b, relu, neighbours, out);
  else
    gather_free_sites<float>(x, w, b, relu, neighbours, out);
  return out;
}

torch::Tensor sparse_conv_relu_fused(const torch::Tensor& features, const torch::Tensor& weight,
                                     const torch::Tensor& bias, const Rulebook& rulebook) {
  const int64_t kernel = rulebook.neighbours.size(1), cin = features.size(1), cout = weight.size(1);
  if (weight.size(0) != kernel * cin || bias.numel() != cout)
    throw invalid_input("sparse_conv_relu_fused: the weight does not fit (K * Cin, Cout) with the bias");
  if (cout > kMaxMlpWidth)  // wide layers: sparse_conv's gather and one GEMM
    return torch::relu(sparse_conv(features, weight.reshape({kernel, cin, cout}), rulebook) + bias);
  return sparse_conv_gather_free(features, weight, bias, true, rulebook.neighbours);
}

void roi_pool_fused(const SparseVolume& volume, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                    const RoiPoolParams& params, const RoiPointMlp& mlp, torch::Tensor& out, int64_t column) {
  const GridNeighbours neighbours(volume, params);
  const auto boxes = rois.to(torch::kCPU, torch::kDouble).contiguous();
  const auto batch = roi_batch.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t r = boxes.size(0), g = params.grid, per_roi = g * g * g, m = params.max_neighbours;
  const int64_t c = mlp.voxel_part.size(1);
  if (out.size(0) != r || out.size(1) != per_roi || column + c > out.size(2) || !out.is_contiguous())
    throw invalid_input("roi_pool_fused: the output does not fit (R, grid^3, columns)");
  if (c > kMaxMlpWidth) throw invalid_input("roi_pool_fused: point MLPs wider than 128 are not supported");
  const auto voxel_part = mlp.voxel_part.contiguous();
  const auto rel_weight = mlp.rel_weight.t().contiguous();  // (3, C)
  const auto weight2 = mlp.weight2.t().contiguous();        // (C in, C out)
  const auto bias2 = mlp.bias2.contiguous();
  const float* a = voxel_part.data_ptr<float>();
  const float* w1 = rel_weight.data_ptr<float>();
  const float* w2 = weight2.data_ptr<float>();
  const float* b2 = bias2.data_ptr<float>();
  const double* bp = boxes.data_ptr<double>();
  const int64_t* bi = batch.data_ptr<int64_t>();
  float* o = out.data_ptr<float>();
  const int64_t stride = out.size(2);

  const CellSearch search(neighbours, bp, bi, r);
  // Each grid point: its cell's neighbours at their positions relative to the point, through the MLP.
#pragma omp parallel
  {
    std::vector<float> rel(static_cast<size_t>(3 * m));
#pragma omp for schedule(dynamic, 2)
    for (int64_t i = 0; i < r; ++i) {
      for (int64_t j = 0; j < per_roi; ++j) {
        const int64_t p = i * per_roi + j;
        const int64_t* neighbour_rows = nullptr;
        const int64_t count = search.neighbours_of(p, neighbour_rows, rel.data());
        pool_point(c, count, neighbour_rows, rel.data(), a, w1, w2, b2, params.max_pool, o + p * stride + column);
      }
    }
  }
}

torch::Tensor roi_pool(const SparseVolume& volume, const RoiPoolQuery& query, const RoiPoolParams& params,
                       const std::function<torch::Tensor(const torch::Tensor&)>& mlp, int64_t num_rois) {
  // Only the (grid point, neighbour) pairs that found a voxel go through the MLP, a few thousand grid points at a
  // time: most grid points have few non-empty voxels in range, and one padded (G, M, 3 + C) tensor of a few hundred
  // MB cost more in page faults than in arithmetic (glibc maps every block over 32 MB afresh; chunks stay in the
  // reused heap). Each chunk's MLP outputs are laid into its own small padded (points, M, C) table and pooled there.
  constexpr int64_t kPointsPerChunk = 4096;
  const auto device = volume.features.device();
  const auto type = volume.features.scalar_type();
  const int64_t g = query.neighbour_rows.size(0), m = query.neighbour_rows.size(1);
  const auto flat = query.neighbour_rows.reshape({-1}).to(torch::kCPU);  // (G * M)
  const auto pairs = flat.ge(0).nonzero().squeeze(1).contiguous();       // (N,) positions in the padded table, sorted
  const auto rows = flat.index_select(0, pairs).to(device);              // (N,) voxel rows
  const auto rel = query.relative.reshape({g * m, 3}).to(torch::kCPU).index_select(0, pairs).to(device, type);
  const int64_t n = pairs.size(0);
  const int64_t* position = pairs.data_ptr<int64_t>();
  std::vector<torch::Tensor> pooled;  // (points of the chunk, Cmlp) each
  for (int64_t first = 0; first < g; first += kPointsPerChunk) {
    const int64_t points = std::min(kPointsPerChunk, g - first);
    // The chunk's pairs: positions in [first * M, (first + points) * M).
    const int64_t lo = std::lower_bound(position, position + n, first * m) - position;
    const int64_t hi = std::lower_bound(position, position + n, (first + points) * m) - position;
    const auto h =
        mlp(torch::cat({rel.narrow(0, lo, hi - lo), volume.features.index_select(0, rows.narrow(0, lo, hi - lo))},
                       1));                                                    // (pairs, Cmlp)
    const auto slots = (pairs.narrow(0, lo, hi - lo) - first * m).to(device);  // (pairs,) in the chunk's table
    const auto fill = params.max_pool ? -std::numeric_limits<double>::infinity() : 0.0;
    const auto table = torch::index_put(torch::full({points * m, h.size(1)}, fill, h.options()), {slots}, h)
                           .reshape({points, m, h.size(1)});  // (points, M, Cmlp)
    const auto count = torch::zeros({points * m}, h.options())
                           .index_fill(0, slots, 1.0)
                           .reshape({points, m})
                           .sum(1, true);                                           // (points, 1) neighbours found
    pooled.push_back(params.max_pool ? table.amax(1).masked_fill(count.eq(0), 0.0)  // no neighbour: zeros
                                     : table.sum(1) / count.clamp_min(1));
  }
  const int64_t per_roi = static_cast<int64_t>(params.grid) * params.grid * params.grid;
  const auto out = torch::cat(pooled, 0);  // (G, Cmlp)
  return out.reshape({num_rois, per_roi, out.size(1)});
}

}  // namespace voxeld::net
