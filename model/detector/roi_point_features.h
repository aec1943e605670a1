// Point-level geometry of RoIs for the second stage (issue 46): for each cell of a RoI's G x G x G grid (the RoI
// head's grid over the box), the frame's points inside it: log(1 + count) and their mean offset from the cell's
// centre in cell sizes (each in [-0.5, 0.5]), zeros for an empty cell. A far car's few points on its front face say
// where that face is to a few centimetres; the 0.4 m voxels' features that the RoI head pools blur it. Torch-free;
// the network turns these into the RoI head's extra inputs (config roi_point_features).
#pragma once

#include <cstdint>
#include <vector>

#include "geometry/box3d.h"

namespace voxeld {

constexpr int kRoiPointFeatures = 4;  // log(1 + count), mean offset x, y, z

// points: n rows of (frame, x, y, z), LiDAR frame; rois with the frame each belongs to. Returns (R, G^3, 4) row-major,
// the grid's cells x-major (ix * G * G + iy * G + iz) in each RoI's own frame (x along its heading).
std::vector<float> roi_point_features(const float* points, int64_t n, const std::vector<Box3D>& rois,
                                      const std::vector<int64_t>& roi_frame, int grid);

}  // namespace voxeld
