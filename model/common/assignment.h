// The linear assignment problem (the Hungarian method, as scipy's linear_sum_assignment and the KITTI devkit's
// Munkres solve it): which rows go with which columns of a cost matrix so that the sum is least. Debian has no
// library for it with real-valued costs (dlib's max_cost_assignment takes integers only), so it is here, once,
// for the tracker and the tracking evaluation.
#pragma once

#include <utility>
#include <vector>

namespace voxeld {

// cost: rows x cols, row-major, every row the same length (a matrix with no rows or no columns assigns nothing).
// A rectangular matrix is solved as the square one padded with zero-cost rows or columns, so exactly
// min(rows, cols) pairs come back, (row, col) sorted by row. O(n^3) shortest augmenting paths (Jonker-Volgenant).
std::vector<std::pair<int, int>> min_cost_assignment(const std::vector<std::vector<double>>& cost);

// The same maximising the sum (scipy's linear_sum_assignment(-score)).
std::vector<std::pair<int, int>> max_score_assignment(const std::vector<std::vector<double>>& score);

}  // namespace voxeld
