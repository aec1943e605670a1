#include "common/assignment.h"

#include <algorithm>
#include <limits>

namespace voxeld {

std::vector<std::pair<int, int>> min_cost_assignment(const std::vector<std::vector<double>>& cost) {
  const int rows = static_cast<int>(cost.size());
  const int cols = rows == 0 ? 0 : static_cast<int>(cost[0].size());
  if (rows == 0 || cols == 0) return {};
  const int n = std::max(rows, cols);
  const auto c = [&](int i, int j) {
    return i < rows && j < cols ? cost[static_cast<size_t>(i)][static_cast<size_t>(j)] : 0.0;
  };
  // Potentials u (rows) and v (columns), 1-based with 0 a sentinel; match[j] = the row holding column j.
  const double inf = std::numeric_limits<double>::infinity();
  // Kept from call to call on a thread: the tracker and the evaluation solve one small problem a frame.
  static thread_local std::vector<double> u, v, least;
  static thread_local std::vector<int> match, way;
  static thread_local std::vector<char> used;
  const size_t size = static_cast<size_t>(n) + 1;
  u.assign(size, 0);
  v.assign(size, 0);
  match.assign(size, 0);
  way.assign(size, 0);
  for (int i = 1; i <= n; ++i) {
    match[0] = i;
    int j0 = 0;
    least.assign(size, inf);
    used.assign(size, 0);
    do {
      used[static_cast<size_t>(j0)] = 1;
      const int i0 = match[static_cast<size_t>(j0)];
      double delta = inf;
      int j1 = 0;
      for (int j = 1; j <= n; ++j) {
        if (used[static_cast<size_t>(j)]) continue;
        const double reduced = c(i0 - 1, j - 1) - u[static_cast<size_t>(i0)] - v[static_cast<size_t>(j)];
        if (reduced < least[static_cast<size_t>(j)]) {
          least[static_cast<size_t>(j)] = reduced;
          way[static_cast<size_t>(j)] = j0;
        }
        if (least[static_cast<size_t>(j)] < delta) {
          delta = least[static_cast<size_t>(j)];
          j1 = j;
        }
      }
      for (int j = 0; j <= n; ++j) {
        if (used[static_cast<size_t>(j)]) {
          u[static_cast<size_t>(match[static_cast<size_t>(j)])] += delta;
          v[static_cast<size_t>(j)] -= delta;
        } else {
          least[static_cast<size_t>(j)] -= delta;
        }
      }
      j0 = j1;
    } while (match[static_cast<size_t>(j0)] != 0);
    do {  // the augmenting path, flipped
      const int j1 = way[static_cast<size_t>(j0)];
      match[static_cast<size_t>(j0)] = match[static_cast<size_t>(j1)];
      j0 = j1;
    } while (j0 != 0);
  }
  std::vector<std::pair<int, int>> pairs;
  for (int j = 1; j <= n; ++j) {
    const int i = match[static_cast<size_t>(j)] - 1;
    if (i < rows && j - 1 < cols) pairs.emplace_back(i, j - 1);
  }
  std::sort(pairs.begin(), pairs.end());
  return pairs;
}

std::vector<std::pair<int, int>> max_score_assignment(const std::vector<std::vector<double>>& score) {
  std::vector<std::vector<double>> cost = score;
  for (auto& row : cost)
    for (double& x : row) x = -x;
  return min_cost_assignment(cost);
}

}  // namespace voxeld
