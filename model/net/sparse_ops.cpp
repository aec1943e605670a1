#include "net/sparse_ops.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <unordered_map>

#include "common/error.h"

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
  for (int64_t k : kernel)
    if (k % 2 == 0) throw invalid_input("submanifold convolution needs odd kernel sides");
  const SiteKey key{shape};
  const auto idx = indices.to(torch::kCPU, torch::kInt64).contiguous();
  const SiteIndex sites(idx, key, batch_size_of(idx));
  const int64_t* p = idx.data_ptr<int64_t>();
  const int64_t n = idx.size(0);
  const int64_t offsets = kernel[0] * kernel[1] * kernel[2];
  std::vector<int64_t> table(static_cast<size_t>(n * offsets), -1);
  int64_t k = 0;
  for (int64_t dz = 0; dz < kernel[0]; ++dz) {
    for (int64_t dy = 0; dy < kernel[1]; ++dy) {
      for (int64_t dx = 0; dx < kernel[2]; ++dx, ++k) {
        // Output o reads input o + (d - k/2): as a centred dense Conv3d with padding k/2.
        const int64_t oz = dz - kernel[0] / 2, oy = dy - kernel[1] / 2, ox = dx - kernel[2] / 2;
        for (int64_t o = 0; o < n; ++o) {
          const int64_t z = p[4 * o + 1] + oz, y = p[4 * o + 2] + oy, x = p[4 * o + 3] + ox;
          if (z < 0 || y < 0 || x < 0 || z >= shape[0] || y >= shape[1] || x >= shape[2]) continue;
          table[static_cast<size_t>(o * offsets + k)] = sites.find(p[4 * o], z, y, x);
        }
      }
    }
  }
  Rulebook rb;
  rb.out_indices = idx;
  rb.out_shape = shape;
  rb.num_out = n;
  rb.neighbours = rows_tensor(table).reshape({n, offsets});
  return rb;
}

Rulebook strided_rulebook(const torch::Tensor& indices, const Int3& shape, const Int3& kernel, const Int3& stride,
                          const Int3& padding) {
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

RoiPoolQuery roi_grid_query(const SparseVolume& volume, const torch::Tensor& rois, const torch::Tensor& roi_batch,
                            const RoiPoolParams& params) {
  const SiteKey key{volume.shape};
  const SiteIndex sites(volume.indices, key, std::max(volume.batch_size, batch_size_of(volume.indices)));
  const auto boxes = rois.to(torch::kCPU, torch::kDouble).contiguous();
  const auto batch = roi_batch.to(torch::kCPU, torch::kInt64).contiguous();
  const int64_t r = boxes.size(0), g = params.grid, per_roi = g * g * g, m = params.max_neighbours;
  std::vector<int64_t> rows(static_cast<size_t>(r * per_roi * m), -1);
  std::vector<float> rel(static_cast<size_t>(r * per_roi * m * 3), 0.0f);
  // Neighbour offsets by increasing Manhattan distance, so the nearest are taken when there are too many.
  std::vector<Int3> offsets;
  const int64_t q = params.query_range;
  for (int64_t dist = 0; dist <= q; ++dist)
    for (int64_t dz = -dist; dz <= dist; ++dz)
      for (int64_t dy = -dist; dy <= dist; ++dy)
        for (int64_t dx = -dist; dx <= dist; ++dx)
          if (std::abs(dz) + std::abs(dy) + std::abs(dx) == dist) offsets.push_back({dz, dy, dx});
  const double* bp = boxes.data_ptr<double>();
  const auto& vs = params.voxel_size;
  const auto& origin = params.origin;
#pragma omp parallel for schedule(dynamic, 4)
  for (int64_t i = 0; i < r; ++i) {
    const double* b = bp + 7 * i;
    const double c = std::cos(b[6]), s = std::sin(b[6]);
    const int64_t bi = batch.data_ptr<int64_t>()[i];
    for (int64_t gz = 0; gz < g; ++gz) {
      for (int64_t gy = 0; gy < g; ++gy) {
        for (int64_t gx = 0; gx < g; ++gx) {
          // Grid point centres in the box frame, rotated by the heading into the LiDAR frame.
          const double lx = ((gx + 0.5) / g - 0.5) * b[3], ly = ((gy + 0.5) / g - 0.5) * b[4];
          const double lz = ((gz + 0.5) / g - 0.5) * b[5];
          const double px = b[0] + c * lx - s * ly, py = b[1] + s * lx + c * ly, pz = b[2] + lz;
          const int64_t vx = static_cast<int64_t>(std::floor((px - origin[0]) / vs[0]));
          const int64_t vy = static_cast<int64_t>(std::floor((py - origin[1]) / vs[1]));
          const int64_t vz = static_cast<int64_t>(std::floor((pz - origin[2]) / vs[2]));
          const int64_t point = (i * g + gz) * g * g + gy * g + gx;
          int64_t found = 0;
          for (const Int3& o : offsets) {
            if (found == m) break;
            const int64_t z = vz + o[0], y = vy + o[1], x = vx + o[2];
            if (z < 0 || y < 0 || x < 0 || z >= volume.shape[0] || y >= volume.shape[1] || x >= volume.shape[2])
              continue;
            if (bi < 0 || bi >= std::max(volume.batch_size, int64_t{1})) continue;
            const int64_t row = sites.find(bi, z, y, x);
            if (row < 0) continue;
            const size_t slot = static_cast<size_t>(point * m + found);
            rows[slot] = row;
            rel[3 * slot] = static_cast<float>(origin[0] + (x + 0.5) * vs[0] - px);
            rel[3 * slot + 1] = static_cast<float>(origin[1] + (y + 0.5) * vs[1] - py);
            rel[3 * slot + 2] = static_cast<float>(origin[2] + (z + 0.5) * vs[2] - pz);
            ++found;
          }
        }
      }
    }
  }
  RoiPoolQuery out;
  out.neighbour_rows = rows_tensor(rows).reshape({r * per_roi, m});
  out.relative = torch::from_blob(rel.data(), {r * per_roi, m, 3}, torch::kFloat32).clone();
  return out;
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
