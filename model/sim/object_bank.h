// A bank of real objects: the points inside every labelled object of real KITTI frames, with its label and the
// range and azimuth it was seen at, pasted into other scenes (synthetic or real) during training and in hybrid
// simulation. Placement keeps the sensor geometry physical: an object is turned about the sensor's z axis (its
// range, elevation and the side the sensor sees stay as recorded), stood on the target scene's ground, and merged
// with the scene so that each ray returns from whichever surface it meets first.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include "geometry/box3d.h"
#include "io/point_cloud.h"
#include "kitti/calib.h"
#include "kitti/label.h"
#include "sim/ground.h"
#include "sim/rng.h"

namespace voxeld::sim {

// The nearest return of a scan in each ray cell (0.2 degrees of azimuth x 0.4 of elevation, about one HDL-64E
// beam): what a ray towards a point meets first.
class RayCellRanges {
 public:
  void add(double x, double y, double z);
  // The nearest return in the cell of the ray through (x, y, z); +inf when the cell holds none.
  double nearest(double x, double y, double z) const;
  // Whether that cell or one of its eight neighbours holds a return.
  bool any_near(double x, double y, double z) const;

 private:
  std::unordered_map<uint64_t, float> nearest_;
};

struct BankObject {
  std::string type;                                            // KITTI class
  Box3D box;                                                   // LiDAR frame, where it was seen
  PointCloud points;                                           // (M, 4) the points inside the box, LiDAR frame
  std::string source;                                          // "ROOT:ID" of its frame
  double range() const { return std::hypot(box.x, box.y); }    // of the box centre in the ground plane, metres
  double azimuth() const { return std::atan2(box.y, box.x); }  // of the box centre
};

struct ObjectBank {
  std::vector<BankObject> objects;
  int count(const std::string& type) const;
};

// The labelled objects of one frame whose type is in `types` (every non-DontCare type when empty) and whose box
// holds at least min_points points.
void add_to_bank(ObjectBank& bank, const PointCloud& points, const std::vector<KittiObject>& labels,
                 const Calibration& calib, const std::string& source, const std::vector<std::string>& types,
                 int min_points);
// Every such object of a KITTI tree's split (ImageSets/SPLIT.txt; every frame when `split` is empty). Throws naming
// the root, the split file or the frame for a missing tree, a missing split or a frame without calibration.
ObjectBank build_object_bank(const std::string& root, const std::string& split, const std::vector<std::string>& types,
                             int min_points);

struct PlacedObject {
  std::string type;
  Box3D box;
  PointCloud points;  // (M, 4)
  double hidden = 0;  // share of its points that the scene hid when it was merged in
};

// The object turned about the sensor's z axis by `angle` and lifted by `dz`.
PlacedObject rotate_about_sensor(const BankObject& object, double angle, double dz = 0);

// An object moved along its ray to a farther range, as the sensor would see it there (far-car augmentation). The box
// and its points move radially, so the same faces face the sensor and the height stays; then each sensor ray keeps
// one return, the nearest, in cells of KITTI's HDL-64E (0.18 degrees of azimuth, its step at 10 Hz, by 0.35 of
// elevation, about its upper block's beam spacing), and each return is kept with probability
// (from / to)^(density_exponent - 2): beyond the rays' spreading (range^-2), real scans lose returns with range
// (dark paint, grazing beams, partial occlusion), so that a car's count falls as range^-density_exponent. 3.6 is
// calibrated on ../shared/kitti's unoccluded cars: their 18 at 10-20 m moved to 35 and 45 m then have the median
// counts of the real ones at 30-40 and 40-50 m (tests/unit/sim_to_real_test.cpp checks it; 2 leaves 4.5 times
// too many at 45 m).
// A move to a nearer range is refused (invalid_input): points cannot be made up.
struct FarPlacement {
  double share = 0;               // of the objects pasted, those moved farther (0: off, no draw)
  double max_range = 50;          // metres: the new ground range is drawn in [its range, max_range]
  double density_exponent = 3.6;  // points fall as range^-exponent
};
PlacedObject move_to_range(const PlacedObject& object, double range, double density_exponent, Rng& rng);
// Where `far` says so (a draw of `share`), a new ground range in [range, far.max_range]; else `range` (no draw
// when the share is 0 or the object is already that far).
double draw_far_range(double range, const FarPlacement& far, Rng& rng);

// How a merge went: the object's points kept and hidden, and the scene's points it removed.
struct MergeStats {
  int object_kept = 0, object_hidden = 0, scene_removed = 0;
};

// Distance along the ray from the sensor (the origin) towards (x, y, z) at which it enters the box; +inf if never.
double ray_enters_box(const Box3D& box, double x, double y, double z);

// Merges an object into a scan along the sensor's rays. Object points with a scene return nearer on their ray
// (a ray cell of 0.2 x 0.4 degrees) are hidden; scene points inside the object's box, or whose ray meets the box
// before them where the object returned light, are removed. Returns the merged scan; the scene is left as it was.
PointCloud paste_along_rays(const PointCloud& scene, const PlacedObject& object, MergeStats* stats = nullptr);

// Pastes up to `count` bank objects of the given classes into a scene. Each is turned about the sensor to an azimuth
// within +-max_azimuth, stood on the estimated ground (where the scan saw ground; at most 0.6 m from its recorded
// height), kept clear of `occupied` boxes (BEV, 0.3 m margin) and of the scene's above-ground points, and merged
// along rays. Returns the placed objects (their boxes appended to `occupied`).
struct PasteOptions {
  int count = 0;
  std::vector<std::string> types = {"Car"};
  double max_azimuth = 0.70;  // radians: KITTI's left camera sees about +-40 degrees
  int min_points_kept = 5;    // an object left with fewer visible points is taken out again
  FarPlacement far;           // objects moved farther along their ray, thinned to that range
};
std::vector<PlacedObject> paste_from_bank(PointCloud& scene, std::vector<Box3D>& occupied, const ObjectBank& bank,
                                          const GroundEstimate& ground, const PasteOptions& options, Rng& rng);

// Points of the scene above the ground (by more than 0.25 m) inside a box grown by `margin` in x and y.
int above_ground_points_in(const PointCloud& scene, const GroundEstimate& ground, const Box3D& box, double margin);

}  // namespace voxeld::sim
