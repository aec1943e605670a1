// Surround detection's geometry (torch-free): a 360-degree scan seen as four quarter-turn sectors that each look like
// the front view a KITTI model is trained on, and the sectors' boxes turned back into the sensor's frame and merged.
//
// Sector k looks along azimuth k * 90 degrees (counter-clockwise, the LiDAR's +x first). Its points are the scan
// turned by -k quarter turns, exactly (coordinate swaps, no sine or cosine), so a scan turned by a quarter turn gives
// the same four sector clouds bit for bit, in another order: fov=full is equivariant to quarter turns by construction.
// A sector keeps the points of its 90-degree wedge plus a margin on both sides (objects across a seam are seen
// whole), and the boxes whose centres lie in its wedge; rotated NMS across all sectors removes an object found on
// both sides of a seam.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "detector/config.h"
#include "detector/targets.h"
#include "io/point_cloud.h"

namespace voxeld {

enum class FieldOfView { Front, Full };
constexpr int kSurroundSectors = 4;

// "front" or "full"; throws InvalidInput naming `what` (the option) for anything else.
FieldOfView parse_field_of_view(const std::string& text, const std::string& what = "fov");
const char* field_of_view_name(FieldOfView fov);

// The cloud (or box) turned about z by `quarters` quarter turns counter-clockwise (negative: clockwise), exactly.
PointCloud turn_quarters(const PointCloud& points, int quarters);
Box3D turn_quarters(const Box3D& box, int quarters);

struct SurroundGeometry {
  std::array<double, 6> sector_range{};  // each sector's grid: the model's, y widened to cover the wedge's corners
  double margin = 0;                     // metres of points kept beyond each side of a wedge
  double full_radius = 0;                // every azimuth is covered out to this range
};
// A sector sees x in the model's [x_min, x_max]; its wedge (|y| <= x) reaches |y| = x_max / sqrt(2) at range x_max,
// so the grid's y half-width grows to that plus the margin, rounded up so that the whole width is a multiple of
// `cells_multiple` cells (the network's largest stride). Never narrower than the model's own y range.
SurroundGeometry surround_geometry(const DetectorConfig& model, double margin, int cells_multiple);

// Sector k's points in the sector's frame: the scan turned by -k quarters, kept within `margin` of the wedge.
PointCloud sector_points(const PointCloud& scan, int sector, double margin);
// Whether a box centre (in a sector's frame) lies in that sector's wedge widened by `tolerance` metres on each side
// (|y| - x <= tolerance * sqrt(2)). With tolerance 0 the seams are half-open (-x <= y < x): each azimuth belongs
// to exactly one sector.
bool centre_in_wedge(const Box3D& box_in_sector, double tolerance = 0);
// Whether the box's bird's-eye footprint contains the sensor (x = y = 0).
bool holds_sensor(const Box3D& box);

// The sectors' boxes (each in its sector's frame, per_sector[k] for sector k) as one set in the sensor's frame:
// those with centres within `tolerance` of their own wedge (a car on a seam, placed just across it by both of
// the sectors that see it, is kept by both and not lost by either), turned back, then rotated NMS per class at
// `nms_iou` (the seams' duplicates), at most max_keep. A box whose footprint holds the sensor itself is dropped: it
// is the vehicle the sensor rides on, which the sector looking back sees in its own returns.
std::vector<ScoredBox> merge_sector_boxes(const std::vector<std::vector<ScoredBox>>& per_sector, double tolerance,
                                          double nms_iou, int max_keep);

}  // namespace voxeld
