#include "detector/surround.h"

#include <cmath>

#include "common/error.h"
#include "geometry/box3d.h"

namespace voxeld {

FieldOfView parse_field_of_view(const std::string& text, const std::string& what) {
  if (text == "front") return FieldOfView::Front;
  if (text == "full") return FieldOfView::Full;
  throw invalid_input(what + " must be front or full, got '" + text + "'");
}

const char* field_of_view_name(FieldOfView fov) {
  return fov == FieldOfView::Full ? "full" : "front";
}

namespace {

int quarter_index(int quarters) {
  return ((quarters % 4) + 4) % 4;
}

// (x, y) turned by q in {0, 1, 2, 3} counter-clockwise quarter turns; negation and swaps only, so exact.
template <typename T>
void turn_xy(T& x, T& y, int q) {
  const T ox = x, oy = y;
  switch (q) {
    case 1: x = -oy, y = ox; break;
    case 2: x = -ox, y = -oy; break;
    case 3: x = oy, y = -ox; break;
    default: break;
  }
}

}  // namespace

PointCloud turn_quarters(const PointCloud& points, int quarters) {
  const int q = quarter_index(quarters);
  PointCloud out = points;
  if (q == 0) return out;
  for (Eigen::Index i = 0; i < out.rows(); ++i) turn_xy(out(i, 0), out(i, 1), q);
  return out;
}

Box3D turn_quarters(const Box3D& box, int quarters) {
  const int q = quarter_index(quarters);
  Box3D b = box;
  turn_xy(b.x, b.y, q);
  b.heading = wrap_angle(box.heading + q * (M_PI / 2));
  return b;
}

SurroundGeometry surround_geometry(const DetectorConfig& model, double margin, int cells_multiple) {
  SurroundGeometry g;
  g.margin = margin;
  g.sector_range = model.point_range;
  const double x_max = model.point_range[3];
  // The whole width (2 * half) a multiple of cells_multiple cells: steps of half that many.
  const double step = model.voxel_size[1] * std::max(1, cells_multiple) / 2;
  const double needed = x_max / std::sqrt(2.0) + margin;
  // Rounded to the micrometre: whole cells, printed as 38.4 and not 38.400000000000006.
  const double half = std::round(std::ceil(needed / step - 1e-9) * step * 1e6) / 1e6;
  g.sector_range[1] = std::min(model.point_range[1], -half);
  g.sector_range[4] = std::max(model.point_range[4], half);
  // Along a sector's axis the range ends at x_max; along a seam at the wedge's corner, |y| = min(x_max, half_y).
  const double half_y = std::min(-g.sector_range[1], g.sector_range[4]);
  g.full_radius = std::min(x_max, std::sqrt(2.0) * std::min(x_max, half_y));
  return g;
}

PointCloud sector_points(const PointCloud& scan, int sector, double margin) {
  const int q = quarter_index(-sector);
  const float reach = static_cast<float>(margin * std::sqrt(2.0));  // |y| - x at perpendicular distance `margin`
  std::vector<Eigen::Index> keep;
  keep.reserve(static_cast<size_t>(scan.rows() / 3));
  for (Eigen::Index i = 0; i < scan.rows(); ++i) {
    float x = scan(i, 0), y = scan(i, 1);
    turn_xy(x, y, q);
    if (std::abs(y) - x <= reach) keep.push_back(i);
  }
  PointCloud out(static_cast<Eigen::Index>(keep.size()), 4);
  for (size_t j = 0; j < keep.size(); ++j) {
    out.row(static_cast<Eigen::Index>(j)) = scan.row(keep[j]);
    turn_xy(out(static_cast<Eigen::Index>(j), 0), out(static_cast<Eigen::Index>(j), 1), q);
  }
  return out;
}

bool centre_in_wedge(const Box3D& b, double tolerance) {
  if (tolerance <= 0) return -b.x <= b.y && b.y < b.x;
  return std::abs(b.y) - b.x <= tolerance * std::sqrt(2.0);
}

bool holds_sensor(const Box3D& b) {
  return point_in_box(b, 0, 0, b.z);  // at the box's own height: the footprint only
}

std::vector<ScoredBox> merge_sector_boxes(const std::vector<std::vector<ScoredBox>>& per_sector, double tolerance,
                                          double nms_iou, int max_keep) {
  std::vector<ScoredBox> all;
  for (size_t k = 0; k < per_sector.size(); ++k) {
    for (const ScoredBox& b : per_sector[k]) {
      if (!centre_in_wedge(b.box, tolerance) || holds_sensor(b.box)) continue;
      all.push_back({turn_quarters(b.box, static_cast<int>(k)), b.score, b.class_index});
    }
  }
  return rotated_nms(std::move(all), nms_iou, max_keep);
}

}  // namespace voxeld
