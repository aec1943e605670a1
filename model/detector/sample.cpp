#include "detector/sample.h"

#include <algorithm>
#include <cmath>

#include "geometry/iou.h"

namespace voxeld {

std::vector<GroundTruth> ground_truth_of(const std::vector<KittiObject>& labels, const Calibration& calib,
                                         const DetectorConfig& config) {
  auto index_of = [&](const std::string& type) {
    for (size_t k = 0; k < config.classes.size(); ++k)
      if (config.classes[k].name == type) return static_cast<int>(k);
    return -2;
  };
  std::vector<GroundTruth> gt;
  for (const KittiObject& o : labels) {
    if (!(o.box.h > 0 && o.box.w > 0 && o.box.l > 0)) continue;  // KITTI's DontCare regions have no 3D box
    if (o.is_dontcare()) {
      // A DontCare with a 3D box (an uncertain pseudo-label): an ignored region for every class.
      gt.push_back({camera_to_lidar_box(o.box, calib), -1});
      continue;
    }
    int k = index_of(o.type);
    if (k == -2) {
      const bool neighbour =
          (o.type == "Van" && index_of("Car") >= 0) || (o.type == "Person_sitting" && index_of("Pedestrian") >= 0);
      if (!neighbour) continue;
      k = -1;
    }
    gt.push_back({camera_to_lidar_box(o.box, calib), k});
  }
  return gt;
}

PointCloud crop_points(const PointCloud& points, const std::optional<Calibration>& calib,
                       const std::optional<ImageSize>& image, const DetectorConfig& config) {
  if (!config.crop_to_camera || !calib) return points;
  return crop_to_field_of_view(points, *calib, image.value_or(kKittiImageSize));
}

Sample make_sample(const KittiFrame& frame, const DetectorConfig& config) {
  Sample s;
  s.id = frame.id;
  s.points = crop_points(frame.points, frame.calib, frame.image_size, config);
  if (frame.calib) s.gt = ground_truth_of(frame.labels, *frame.calib, config);
  return s;
}

GtDatabase build_gt_database(const std::vector<Sample>& samples, int min_points) {
  GtDatabase db;
  for (const Sample& s : samples) {
    for (const GroundTruth& g : s.gt) {
      if (g.class_index < 0) continue;
      std::vector<int> inside;
      for (Eigen::Index i = 0; i < s.points.rows(); ++i) {
        if (point_in_box(g.box, s.points(i, 0), s.points(i, 1), s.points(i, 2))) inside.push_back(static_cast<int>(i));
      }
      if (static_cast<int>(inside.size()) < min_points) continue;
      PointCloud pts(static_cast<Eigen::Index>(inside.size()), 4);
      for (size_t k = 0; k < inside.size(); ++k) pts.row(static_cast<Eigen::Index>(k)) = s.points.row(inside[k]);
      db.entries.push_back({g.box, g.class_index, std::move(pts)});
    }
  }
  for (size_t i = 0; i < db.entries.size(); ++i) {
    const auto k = static_cast<size_t>(db.entries[i].class_index);
    if (db.by_class.size() <= k) db.by_class.resize(k + 1);
    db.by_class[k].push_back(i);
  }
  db.by_class.erase(std::remove_if(db.by_class.begin(), db.by_class.end(), [](const auto& v) { return v.empty(); }),
                    db.by_class.end());
  return db;
}

namespace {

bool collides(const Box3D& box, const std::vector<GroundTruth>& others, size_t skip) {
  for (size_t j = 0; j < others.size(); ++j) {
    if (j != skip && rotated_intersection_area(bev_rect(box), bev_rect(others[j].box)) > 0) return true;
  }
  return false;
}

PointCloud remove_inside(const PointCloud& points, const std::vector<Box3D>& boxes) {
  const std::vector<bool> inside = points_in_any_box(boxes, points);
  const auto keep = static_cast<Eigen::Index>(std::count(inside.begin(), inside.end(), false));
  PointCloud out(keep, 4);
  Eigen::Index k = 0;
  for (Eigen::Index i = 0; i < points.rows(); ++i)
    if (!inside[static_cast<size_t>(i)]) out.row(k++) = points.row(i);
  return out;
}

std::vector<Box3D> boxes_of(const std::vector<GroundTruth>& gt) {
  std::vector<Box3D> out;
  for (const GroundTruth& g : gt) out.push_back(g.box);
  return out;
}

sim::FarPlacement far_placement(const DetectorConfig& c) {
  sim::FarPlacement far;
  far.share = c.aug_far_share;
  far.max_range = c.aug_far_max_range;
  far.density_exponent = c.aug_far_density_exponent;
  return far;
}

// Objects moved farther joined to the scene along the rays, the nearest first: a point is hidden where its ray meets
// a nearer scene return (a ray cell of 0.2 x 0.4 degrees) or a nearer moved object's box, as a far car is behind
// what stands before it. An object left with fewer than min_points points loses its label. (What a moved object
// hides behind itself is left: background beyond 30-50 m.)
void add_occluded(Sample& s, std::vector<std::pair<size_t, sim::PlacedObject>>& moved, int min_points) {
  constexpr double kMargin = 0.2;  // metres: returns this close along a ray are the same surface's
  sim::RayCellRanges scene;
  for (Eigen::Index i = 0; i < s.points.rows(); ++i) scene.add(s.points(i, 0), s.points(i, 1), s.points(i, 2));
  std::sort(moved.begin(), moved.end(), [](const auto& a, const auto& b) {
    return std::hypot(a.second.box.x, a.second.box.y) < std::hypot(b.second.box.x, b.second.box.y);
  });
  std::vector<size_t> unlabelled;
  std::vector<const Box3D*> in_front;  // the moved objects kept so far, all nearer than the next
  Eigen::Index extra = 0;
  for (auto& [gt_index, o] : moved) {
    std::vector<Eigen::Index> visible;
    for (Eigen::Index i = 0; i < o.points.rows(); ++i) {
      const double x = o.points(i, 0), y = o.points(i, 1), z = o.points(i, 2);
      const double r = std::sqrt(x * x + y * y + z * z);
      // A nearer moved object blocks its whole silhouette: returns lost to its paint still stop the ray.
      const bool behind_moved = std::any_of(in_front.begin(), in_front.end(), [&](const Box3D* b) {
        return sim::ray_enters_box(*b, x, y, z) < r - kMargin;
      });
      if (!behind_moved && scene.nearest(x, y, z) >= r - kMargin) visible.push_back(i);
    }
    if (static_cast<int>(visible.size()) < min_points) {
      unlabelled.push_back(gt_index);
      o.points.resize(0, 4);
      continue;
    }
    o.points = PointCloud(o.points(visible, Eigen::all));
    in_front.push_back(&o.box);
    extra += o.points.rows();
  }
  PointCloud merged(s.points.rows() + extra, 4);
  merged.topRows(s.points.rows()) = s.points;
  Eigen::Index at = s.points.rows();
  for (const auto& m : moved) {
    merged.middleRows(at, m.second.points.rows()) = m.second.points;
    at += m.second.points.rows();
  }
  s.points = std::move(merged);
  std::sort(unlabelled.rbegin(), unlabelled.rend());  // erased from the back: the others' indices hold
  for (const size_t g : unlabelled) s.gt.erase(s.gt.begin() + static_cast<std::ptrdiff_t>(g));
}

// Pasting `count` bank objects of the config's classes.
sim::PasteOptions paste_options(const DetectorConfig& c, int count) {
  sim::PasteOptions paste;
  paste.count = count;
  paste.types.clear();
  for (const AnchorClass& k : c.classes) paste.types.push_back(k.name);
  paste.far = far_placement(c);
  return paste;
}

}  // namespace

void augment(Sample& s, const DetectorConfig& c, const GtDatabase* db, sim::Rng& rng, const sim::ObjectBank* bank,
             const sim::ObjectBank* negatives) {
  // Ground-truth sampling: paste objects from other frames where they were, if they collide with nothing.
  if (db != nullptr && !db->entries.empty() && c.aug_gt_sampling > 0) {
    const sim::FarPlacement far = far_placement(c);
    std::vector<const GtDatabase::Entry*> pasted;
    std::vector<std::pair<size_t, sim::PlacedObject>> moved;  // (its index in s.gt, the entry moved farther)
    for (int attempt = 0;
         attempt < c.aug_gt_sampling * 3 && static_cast<int>(pasted.size() + moved.size()) < c.aug_gt_sampling;
         ++attempt) {
      // (One class: no draw, so a car model's augmentation stream is what it was.)
      const size_t k = db->by_class.size() > 1 ? static_cast<size_t>(rng.next() % db->by_class.size()) : 0;
      const std::vector<size_t>& of_class = db->by_class[k];
      const auto& e = db->entries[of_class[static_cast<size_t>(rng.next() % of_class.size())]];
      // Moved farther only where the scene's ground is known: stood on it there (as the bank's objects are, within
      // 0.6 m of where it stood) and clear of the scene's above-ground points, not cut into a wall or a tree.
      const double range = std::hypot(e.box.x, e.box.y);
      const double far_range = s.ground ? sim::draw_far_range(range, far, rng) : range;
      if (far_range > range) {
        sim::PlacedObject o = sim::move_to_range({"", e.box, e.points, 0}, far_range, far.density_exponent, rng);
        if (!s.ground->observed(o.box.x, o.box.y)) continue;
        const double dz = s.ground->height(o.box.x, o.box.y) - (o.box.z - o.box.dz / 2);
        if (std::abs(dz) > 0.6) continue;
        o.box.z += dz;
        o.points.col(2).array() += static_cast<float>(dz);
        if (o.points.rows() < c.aug_gt_min_points || collides(o.box, s.gt, s.gt.size()) ||
            sim::above_ground_points_in(s.points, *s.ground, o.box, 0.2) > 3)
          continue;
        s.gt.push_back({o.box, e.class_index});
        moved.emplace_back(s.gt.size() - 1, std::move(o));
        continue;
      }
      if (collides(e.box, s.gt, s.gt.size())) continue;
      s.gt.push_back({e.box, e.class_index});
      pasted.push_back(&e);
    }
    if (!pasted.empty() || !moved.empty()) {
      std::vector<Box3D> boxes;
      Eigen::Index extra = 0;
      for (const auto* e : pasted) boxes.push_back(e->box), extra += e->points.rows();
      for (const auto& m : moved) boxes.push_back(m.second.box);
      PointCloud kept = remove_inside(s.points, boxes);
      PointCloud merged(kept.rows() + extra, 4);
      merged.topRows(kept.rows()) = kept;
      Eigen::Index at = kept.rows();
      for (const auto* e : pasted) {
        merged.middleRows(at, e->points.rows()) = e->points;
        at += e->points.rows();
      }
      s.points = std::move(merged);
      if (!moved.empty()) add_occluded(s, moved, c.aug_gt_min_points);
    }
  }

  // Real objects from the bank, placed as the sensor would have seen them there.
  if (bank != nullptr && c.aug_bank_objects > 0 && s.ground) {
    std::vector<Box3D> occupied = boxes_of(s.gt);
    const sim::PasteOptions paste = paste_options(c, c.aug_bank_objects);
    for (const sim::PlacedObject& p : sim::paste_from_bank(s.points, occupied, *bank, *s.ground, paste, rng)) {
      for (size_t k = 0; k < c.classes.size(); ++k)
        if (c.classes[k].name == p.type) s.gt.push_back({p.box, static_cast<int>(k)});
    }
  }

  // Per-object rotation about the box centre and translation, with the box's points.
  if (c.aug_object_rotation > 0 || c.aug_object_translation > 0) {
    for (size_t g = 0; g < s.gt.size(); ++g) {
      Box3D moved = s.gt[g].box;
      const double angle = rng.uniform(-c.aug_object_rotation, c.aug_object_rotation);
      const double tx = rng.normal(0, c.aug_object_translation), ty = rng.normal(0, c.aug_object_translation);
      moved.heading = wrap_angle(moved.heading + angle);
      moved.x += tx;
      moved.y += ty;
      if (collides(moved, s.gt, g)) continue;
      const Box3D old = s.gt[g].box;
      const double ca = std::cos(angle), sa = std::sin(angle);
      // The box's own points move with it (the seed's perturbation); what lies where it lands stays, as in the seed.
      std::vector<bool> in_old(static_cast<size_t>(s.points.rows()));
      for (Eigen::Index i = 0; i < s.points.rows(); ++i)
        in_old[static_cast<size_t>(i)] = point_in_box(old, s.points(i, 0), s.points(i, 1), s.points(i, 2));
      for (Eigen::Index i = 0; i < s.points.rows(); ++i) {
        if (!in_old[static_cast<size_t>(i)]) continue;
        const double dx = s.points(i, 0) - old.x, dy = s.points(i, 1) - old.y;
        s.points(i, 0) = static_cast<float>(old.x + ca * dx - sa * dy + tx);
        s.points(i, 1) = static_cast<float>(old.y + sa * dx + ca * dy + ty);
      }
      s.gt[g].box = moved;
    }
  }

  // Hard negatives, once every object has its place: real clutter a model read as an object, placed as the bank's
  // objects are (clear of every box and of the scene's above-ground points) but given no label.
  if (negatives != nullptr && c.aug_negative_objects > 0 && s.ground) {
    std::vector<Box3D> occupied = boxes_of(s.gt);
    const sim::PasteOptions paste = paste_options(c, c.aug_negative_objects);
    sim::paste_from_bank(s.points, occupied, *negatives, *s.ground, paste, rng);
  }

  // Global flip (mirror y), rotation about z and scaling.
  const bool flip = c.aug_flip && rng.chance(0.5);
  const double rotation = rng.uniform(-c.aug_global_rotation, c.aug_global_rotation);
  const double scale = rng.uniform(c.aug_global_scale[0], c.aug_global_scale[1]);
  const double cr = std::cos(rotation), sr = std::sin(rotation);
  for (Eigen::Index i = 0; i < s.points.rows(); ++i) {
    double x = s.points(i, 0), y = s.points(i, 1);
    if (flip) y = -y;
    s.points(i, 0) = static_cast<float>(scale * (cr * x - sr * y));
    s.points(i, 1) = static_cast<float>(scale * (sr * x + cr * y));
    s.points(i, 2) = static_cast<float>(scale * s.points(i, 2));
  }
  for (GroundTruth& g : s.gt) {
    Box3D& b = g.box;
    if (flip) b.y = -b.y, b.heading = -b.heading;
    const double x = b.x, y = b.y;
    b.x = scale * (cr * x - sr * y);
    b.y = scale * (sr * x + cr * y);
    b.z *= scale;
    b.dx *= scale, b.dy *= scale, b.dz *= scale;
    b.heading = wrap_angle(b.heading + rotation);
  }
}

}  // namespace voxeld
