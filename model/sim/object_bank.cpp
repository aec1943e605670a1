#include "sim/object_bank.h"

#include <algorithm>
#include <cmath>

#include "common/error.h"
#include "geometry/iou.h"
#include "kitti/camera_geometry.h"
#include "kitti/dataset.h"

namespace voxeld::sim {

namespace {

constexpr double kAzimuthCell = 0.2 * M_PI / 180, kElevationCell = 0.4 * M_PI / 180;

struct RayCell {
  int azimuth, elevation;
};
// Both indices as 32-bit patterns in one 64-bit key (unsigned: no shift of a negative value).
uint64_t key_of(const RayCell& c) {
  return (static_cast<uint64_t>(static_cast<uint32_t>(c.azimuth)) << 32) | static_cast<uint32_t>(c.elevation);
}

RayCell ray_cell(double x, double y, double z) {
  const double azimuth = std::atan2(y, x), elevation = std::atan2(z, std::hypot(x, y));
  return {static_cast<int>(std::floor(azimuth / kAzimuthCell)),
          static_cast<int>(std::floor(elevation / kElevationCell))};
}

double range_of(const PointCloud& p, Eigen::Index i) {
  return std::sqrt(double(p(i, 0)) * p(i, 0) + double(p(i, 1)) * p(i, 1) + double(p(i, 2)) * p(i, 2));
}

PointCloud rows_where(const PointCloud& p, const std::vector<char>& keep) {
  const auto n = static_cast<Eigen::Index>(std::count(keep.begin(), keep.end(), 1));
  PointCloud out(n, 4);
  Eigen::Index k = 0;
  for (Eigen::Index i = 0; i < p.rows(); ++i)
    if (keep[static_cast<size_t>(i)]) out.row(k++) = p.row(i);
  return out;
}

}  // namespace

double ray_enters_box(const Box3D& b, double tx, double ty, double tz) {
  const double c = std::cos(b.heading), s = std::sin(b.heading);
  // Origin and direction in the box's frame.
  const double ox = c * (-b.x) + s * (-b.y), oy = -s * (-b.x) + c * (-b.y), oz = -b.z;
  const double dx = c * tx + s * ty, dy = -s * tx + c * ty, dz = tz;
  const double half[3] = {b.dx / 2, b.dy / 2, b.dz / 2}, o[3] = {ox, oy, oz}, d[3] = {dx, dy, dz};
  double t0 = 0, t1 = 1;  // parametrised along origin -> target
  for (int k = 0; k < 3; ++k) {
    if (std::abs(d[k]) < 1e-12) {
      if (std::abs(o[k]) > half[k]) return INFINITY;
      continue;
    }
    double a = (-half[k] - o[k]) / d[k], bb = (half[k] - o[k]) / d[k];
    if (a > bb) std::swap(a, bb);
    t0 = std::max(t0, a), t1 = std::min(t1, bb);
    if (t0 > t1) return INFINITY;
  }
  return t0 * std::sqrt(tx * tx + ty * ty + tz * tz);
}

void RayCellRanges::add(double x, double y, double z) {
  const float r = static_cast<float>(std::sqrt(x * x + y * y + z * z));
  auto [it, added] = nearest_.emplace(key_of(ray_cell(x, y, z)), r);
  if (!added) it->second = std::min(it->second, r);
}

double RayCellRanges::nearest(double x, double y, double z) const {
  const auto it = nearest_.find(key_of(ray_cell(x, y, z)));
  return it == nearest_.end() ? INFINITY : it->second;
}

bool RayCellRanges::any_near(double x, double y, double z) const {
  const RayCell c = ray_cell(x, y, z);
  for (int da = -1; da <= 1; ++da)
    for (int de = -1; de <= 1; ++de)
      if (nearest_.count(key_of({c.azimuth + da, c.elevation + de}))) return true;
  return false;
}

int ObjectBank::count(const std::string& type) const {
  return static_cast<int>(
      std::count_if(objects.begin(), objects.end(), [&](const BankObject& o) { return o.type == type; }));
}

void add_to_bank(ObjectBank& bank, const PointCloud& points, const std::vector<KittiObject>& labels,
                 const Calibration& calib, const std::string& source, const std::vector<std::string>& types,
                 int min_points) {
  for (const KittiObject& label : labels) {
    if (label.is_dontcare() || !(label.box.h > 0 && label.box.w > 0 && label.box.l > 0)) continue;
    if (!types.empty() && std::find(types.begin(), types.end(), label.type) == types.end()) continue;
    BankObject o;
    o.type = label.type;
    o.box = camera_to_lidar_box(label.box, calib);
    o.source = source;
    std::vector<char> inside(static_cast<size_t>(points.rows()), 0);
    for (Eigen::Index i = 0; i < points.rows(); ++i)
      inside[static_cast<size_t>(i)] = point_in_box(o.box, points(i, 0), points(i, 1), points(i, 2)) ? 1 : 0;
    o.points = rows_where(points, inside);
    if (o.points.rows() < min_points) continue;
    bank.objects.push_back(std::move(o));
  }
}

ObjectBank build_object_bank(const std::string& root, const std::string& split, const std::vector<std::string>& types,
                             int min_points) {
  const KittiIndex index = KittiIndex::open(root);
  ObjectBank bank;
  for (const std::string& id : index.split_frames(split)) {
    const KittiFrame frame = index.load(id);
    if (!frame.calib) throw not_found(root + ": frame " + id + " has no calibration");
    add_to_bank(bank, frame.points, frame.labels, *frame.calib, root + ":" + id, types, min_points);
  }
  return bank;
}

PlacedObject rotate_about_sensor(const BankObject& object, double angle, double dz) {
  const double c = std::cos(angle), s = std::sin(angle);
  PlacedObject p;
  p.type = object.type;
  p.box = object.box;
  p.box.x = c * object.box.x - s * object.box.y;
  p.box.y = s * object.box.x + c * object.box.y;
  p.box.z += dz;
  p.box.heading = wrap_angle(object.box.heading + angle);
  p.points = object.points;
  for (Eigen::Index i = 0; i < p.points.rows(); ++i) {
    const double x = object.points(i, 0), y = object.points(i, 1);
    p.points(i, 0) = static_cast<float>(c * x - s * y);
    p.points(i, 1) = static_cast<float>(s * x + c * y);
    p.points(i, 2) = static_cast<float>(object.points(i, 2) + dz);
  }
  return p;
}

PlacedObject move_to_range(const PlacedObject& object, double range, double density_exponent, Rng& rng) {
  const double from = std::hypot(object.box.x, object.box.y);
  if (!(range >= from - 1e-9) || !(from > 0))
    throw invalid_input("move_to_range: an object at " + std::to_string(from) + " m cannot be moved to " +
                        std::to_string(range) + " m (only farther: points cannot be made up)");
  const double ux = object.box.x / from, uy = object.box.y / from, shift = range - from;
  PlacedObject out;
  out.type = object.type;
  out.box = object.box;
  out.box.x += shift * ux;
  out.box.y += shift * uy;
  // Each moved point in its sensor cell; the nearest return of a cell is the one the ray sees.
  constexpr double kAzimuth = 0.18 * M_PI / 180, kElevation = 0.35 * M_PI / 180;
  const PointCloud& p = object.points;
  std::unordered_map<uint64_t, std::pair<double, Eigen::Index>> nearest;
  nearest.reserve(static_cast<size_t>(p.rows()));
  for (Eigen::Index i = 0; i < p.rows(); ++i) {
    const double x = p(i, 0) + shift * ux, y = p(i, 1) + shift * uy, z = p(i, 2);
    const double ground_range = std::hypot(x, y);
    const RayCell cell{static_cast<int>(std::floor(std::atan2(y, x) / kAzimuth)),
                       static_cast<int>(std::floor(std::atan2(z, ground_range) / kElevation))};
    const double r = std::hypot(ground_range, z);
    auto [it, added] = nearest.emplace(key_of(cell), std::make_pair(r, i));
    if (!added && r < it->second.first) it->second = {r, i};
  }
  std::vector<Eigen::Index> kept;
  for (const auto& [key, hit] : nearest) kept.push_back(hit.second);
  std::sort(kept.begin(), kept.end());  // the object's own order, whatever the map's
  // Returns lost with range beyond the rays' spreading: drawn in point order, so a seed gives one result.
  const double keep = std::pow(from / range, std::max(0.0, density_exponent - 2));
  std::vector<char> take(static_cast<size_t>(p.rows()), 0);
  for (const Eigen::Index i : kept) take[static_cast<size_t>(i)] = keep >= 1 || rng.chance(keep) ? 1 : 0;
  out.points = rows_where(p, take);
  for (Eigen::Index i = 0; i < out.points.rows(); ++i) {
    out.points(i, 0) = static_cast<float>(out.points(i, 0) + shift * ux);
    out.points(i, 1) = static_cast<float>(out.points(i, 1) + shift * uy);
  }
  return out;
}

double draw_far_range(double range, const FarPlacement& far, Rng& rng) {
  if (far.share <= 0 || range >= far.max_range || !rng.chance(far.share)) return range;
  return rng.uniform(range, far.max_range);
}

PointCloud paste_along_rays(const PointCloud& scene, const PlacedObject& object, MergeStats* stats_out) {
  constexpr double kMargin = 0.2;  // metres: returns this close along a ray are the same surface's
  MergeStats stats;
  // The nearest scene return in each ray cell, and whether each scene point lies inside the object's box.
  RayCellRanges scene_nearest;
  std::vector<char> keep_scene(static_cast<size_t>(scene.rows()), 1);
  for (Eigen::Index i = 0; i < scene.rows(); ++i) {
    if (point_in_box(object.box, scene(i, 0), scene(i, 1), scene(i, 2)))
      keep_scene[static_cast<size_t>(i)] = 0;
    else
      scene_nearest.add(scene(i, 0), scene(i, 1), scene(i, 2));
  }
  // Object points hidden behind a nearer scene return; the cells where the object returns light.
  const PointCloud& p = object.points;
  std::vector<char> keep_object(static_cast<size_t>(p.rows()), 1);
  RayCellRanges object_lit;
  for (Eigen::Index i = 0; i < p.rows(); ++i) {
    if (scene_nearest.nearest(p(i, 0), p(i, 1), p(i, 2)) < range_of(p, i) - kMargin) {
      keep_object[static_cast<size_t>(i)] = 0;
      ++stats.object_hidden;
      continue;
    }
    ++stats.object_kept;
    object_lit.add(p(i, 0), p(i, 1), p(i, 2));
  }
  // Scene points inside the box, or behind the object: the ray meets the box first where the object returned
  // light in that cell or a neighbouring one (windows and gaps between the object's points let rays through).
  for (Eigen::Index i = 0; i < scene.rows(); ++i) {
    char& keep = keep_scene[static_cast<size_t>(i)];
    if (keep && stats.object_kept > 0 && object_lit.any_near(scene(i, 0), scene(i, 1), scene(i, 2)) &&
        ray_enters_box(object.box, scene(i, 0), scene(i, 1), scene(i, 2)) < range_of(scene, i) - kMargin)
      keep = 0;
    if (!keep) ++stats.scene_removed;
  }
  const PointCloud kept_scene = rows_where(scene, keep_scene);
  const PointCloud kept_object = rows_where(p, keep_object);
  PointCloud merged(kept_scene.rows() + kept_object.rows(), 4);
  merged.topRows(kept_scene.rows()) = kept_scene;
  merged.bottomRows(kept_object.rows()) = kept_object;
  if (stats_out != nullptr) *stats_out = stats;
  return merged;
}

int above_ground_points_in(const PointCloud& scene, const GroundEstimate& ground, const Box3D& box, double margin) {
  Box3D grown = box;
  grown.dx += 2 * margin, grown.dy += 2 * margin;
  const double bottom = box.z - box.dz / 2, top = box.z + box.dz / 2;
  const double reach = 0.5 * std::hypot(grown.dx, grown.dy);
  Box3D column = grown;  // from the box's bottom to 0.3 m over its top
  column.z = (bottom + top + 0.3) / 2, column.dz = top + 0.3 - bottom;
  int count = 0;
  for (Eigen::Index i = 0; i < scene.rows(); ++i) {
    const double x = scene(i, 0), y = scene(i, 1), z = scene(i, 2);
    if (std::abs(x - box.x) > reach || std::abs(y - box.y) > reach || z > top + 0.3) continue;
    if (z < std::max(bottom, ground.height(x, y)) + 0.25) continue;
    if (point_in_box(column, x, y, z)) ++count;
  }
  return count;
}

namespace {

// Whether a new object would leave one placed before it (farther on the same rays) with fewer than min_points_kept
// points: its label would mark what the scan no longer shows.
bool hides_placed(const Box3D& box, const std::vector<PlacedObject>& placed, const PointCloud& merged,
                  const PasteOptions& options) {
  const double range = std::hypot(box.x, box.y), reach = 0.5 * std::hypot(box.dx, box.dy);
  for (const PlacedObject& p : placed) {
    const double r = std::hypot(p.box.x, p.box.y), half = 0.5 * std::hypot(p.box.dx, p.box.dy);
    const double apart = std::abs(wrap_angle(std::atan2(p.box.y, p.box.x) - std::atan2(box.y, box.x)));
    if (r + half < range - reach ||
        apart > std::asin(std::min(1.0, reach / range)) + std::asin(std::min(1.0, half / r)))
      continue;  // nearer, or on other rays
    if (count_points_in_box(p.box, merged) < options.min_points_kept) return true;
  }
  return false;
}

}  // namespace

std::vector<PlacedObject> paste_from_bank(PointCloud& scene, std::vector<Box3D>& occupied, const ObjectBank& bank,
                                          const GroundEstimate& ground, const PasteOptions& options, Rng& rng) {
  // The candidates by class, in the order of options.types: a class is drawn first, then one object of it, so a
  // bank of 374 cars and 41 pedestrians pastes each class as often (as the ground-truth database samples).
  std::vector<std::vector<const BankObject*>> by_type;
  for (const std::string& type : options.types) {
    std::vector<const BankObject*> of_type;
    for (const BankObject& o : bank.objects)
      if (o.type == type) of_type.push_back(&o);
    if (!of_type.empty()) by_type.push_back(std::move(of_type));
  }
  std::vector<PlacedObject> placed;
  if (by_type.empty() || options.count <= 0) return placed;
  for (int attempt = 0; attempt < options.count * 4 && static_cast<int>(placed.size()) < options.count; ++attempt) {
    // (One class: no draw, so a car model's augmentation stream is what it was.)
    const auto& candidates = by_type[by_type.size() > 1 ? static_cast<size_t>(rng.next() % by_type.size()) : 0];
    const BankObject& source = *candidates[static_cast<size_t>(rng.next() % candidates.size())];
    const double azimuth = rng.uniform(-options.max_azimuth, options.max_azimuth);
    const double range = draw_far_range(source.range(), options.far, rng);
    // Where the turn (and the move) puts the box: ground seen there, and within reach of its recorded height.
    const double x = range * std::cos(azimuth), y = range * std::sin(azimuth);
    if (!ground.observed(x, y)) continue;  // no ground seen there: a wall, an occlusion
    const double dz = ground.height(x, y) - (source.box.z - source.box.dz / 2);
    if (std::abs(dz) > 0.6) continue;
    PlacedObject candidate = rotate_about_sensor(source, azimuth - source.azimuth(), dz);
    if (range > source.range()) candidate = move_to_range(candidate, range, options.far.density_exponent, rng);
    Rect2D footprint = bev_rect(candidate.box);
    footprint.length += 0.6, footprint.width += 0.6;
    const bool collides = std::any_of(occupied.begin(), occupied.end(), [&](const Box3D& b) {
      return rotated_intersection_area(footprint, bev_rect(b)) > 0;
    });
    if (collides || above_ground_points_in(scene, ground, candidate.box, 0.2) > 3) continue;
    MergeStats stats;
    PointCloud merged = paste_along_rays(scene, candidate, &stats);
    if (stats.object_kept < options.min_points_kept || hides_placed(candidate.box, placed, merged, options)) continue;
    scene = std::move(merged);
    candidate.hidden = static_cast<double>(stats.object_hidden) / (stats.object_kept + stats.object_hidden);
    occupied.push_back(candidate.box);
    placed.push_back(std::move(candidate));
  }
  return placed;
}

}  // namespace voxeld::sim
