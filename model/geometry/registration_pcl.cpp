// The translation unit that includes PCL's registration and filters (kept apart: PCL headers are heavy).
// GCC 12 misreads Eigen's unaligned SSE loads in the SVD step PCL's ICP instantiates as out of bounds
// (-Warray-bounds, a known false positive); off for this file, before any header brings in xmmintrin.h.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Warray-bounds"
#endif
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/registration/icp.h>

#include <functional>
#include <memory>

#include "common/error.h"
#include "geometry/registration.h"

namespace voxeld {

namespace {

// The points a registration uses (above the ground, between min_range and max_range), one a voxel of `voxel` m.
pcl::PointCloud<pcl::PointXYZ>::Ptr thinned(const PointCloud& points, const RegistrationOptions& o, double voxel) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr all(new pcl::PointCloud<pcl::PointXYZ>);
  const double far = o.max_range * o.max_range, near = o.min_range * o.min_range;
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const float x = points(i, 0), y = points(i, 1), z = points(i, 2);
    const double r2 = static_cast<double>(x) * x + static_cast<double>(y) * y;
    if (r2 <= far && r2 >= near && z >= o.min_height) all->push_back({x, y, z});
  }
  pcl::PointCloud<pcl::PointXYZ>::Ptr out(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(all);
  const float leaf = static_cast<float>(voxel);
  grid.setLeafSize(leaf, leaf, leaf);
  grid.filter(*out);
  return out;
}

void need_points(const pcl::PointCloud<pcl::PointXYZ>& cloud, const RegistrationOptions& o) {
  if (cloud.size() < 100) {
    throw invalid_input("scan registration: a scan has " + std::to_string(cloud.size()) + " points within " +
                        std::to_string(static_cast<int>(o.max_range)) + " m after thinning; need 100");
  }
}

// A fixed scan made ready once, for every scan aligned onto it: thinned, and held by the ICP that keeps its KD-tree.
class FixedScan {
 public:
  FixedScan(const PointCloud& points, const RegistrationOptions& o) : options_(o) {
    if (!(o.voxel > 0 && o.fixed_voxel > 0 && o.max_distance > 0 && o.iterations > 0))
      throw invalid_input("scan registration: need voxels, a match distance and iterations > 0");
    const auto target = thinned(points, o, o.fixed_voxel);
    need_points(*target, o);
    icp_.setInputTarget(target);
    icp_.setMaxCorrespondenceDistance(o.max_distance);
    icp_.setMaximumIterations(o.iterations);
    icp_.setTransformationEpsilon(1e-8);
    icp_.setEuclideanFitnessEpsilon(1e-6);
  }

  ScanRegistration align(const PointCloud& moving, const Eigen::Isometry3d& guess) {
    const auto source = thinned(moving, options_, options_.voxel);
    need_points(*source, options_);
    icp_.setInputSource(source);
    pcl::PointCloud<pcl::PointXYZ> aligned;
    icp_.align(aligned, guess.matrix().cast<float>());
    ScanRegistration r;
    const Eigen::Matrix4d m = icp_.getFinalTransformation().cast<double>();
    r.converged = icp_.hasConverged() && m.allFinite();
    if (!r.converged) {
      r.motion = guess;  // no better estimate than where it started
      return r;
    }
    r.fitness = icp_.getFitnessScore(options_.max_distance);
    // PCL's float result has its rotation off orthonormal by ~1e-6; chained transforms (Isometry3d inverts by the
    // transpose) grow that into a scale (4% after ten keyframe steps on drive 0052): a rotation again.
    r.motion.linear() = Eigen::Quaterniond(Eigen::Matrix3d(m.topLeftCorner<3, 3>())).normalized().toRotationMatrix();
    r.motion.translation() = m.topRightCorner<3, 1>();
    return r;
  }

 private:
  RegistrationOptions options_;
  pcl::IterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ> icp_;
};

}  // namespace

ScanRegistration register_scans(const PointCloud& fixed, const PointCloud& moving, const Eigen::Isometry3d& guess,
                                const RegistrationOptions& options) {
  return FixedScan(fixed, options).align(moving, guess);
}

std::vector<Eigen::Isometry3d> sequence_poses(const std::vector<PointCloud>& scans, const RegistrationOptions& options,
                                              const std::function<void(size_t, const Eigen::Isometry3d&)>& progress) {
  std::vector<Eigen::Isometry3d> poses;
  if (scans.empty()) return poses;
  poses.push_back(Eigen::Isometry3d::Identity());
  // Each scan against the last keyframe, from where the previous step predicts it: over consecutive scans 0.2 m
  // apart ICP comes up ~20% short (the sampling pattern moves with the sensor) and chained pairs add that up; over
  // a metre or more it does not (drive 0052, raw scans 7 -> 14: 1.595 m, the labelled parked cars 1.60).
  size_t key = 0;
  auto keyframe = std::make_unique<FixedScan>(scans[0], options);
  Eigen::Isometry3d step = Eigen::Isometry3d::Identity();
  for (size_t i = 1; i < scans.size(); ++i) {
    const Eigen::Isometry3d predicted = poses[i - 1] * step;
    const Eigen::Isometry3d from_key = keyframe->align(scans[i], poses[key].inverse() * predicted).motion;
    poses.push_back(poses[key] * from_key);
    step = poses[i - 1].inverse() * poses[i];
    if ((from_key.translation().norm() >= options.keyframe_distance || i - key >= 10) && i + 1 < scans.size()) {
      key = i;
      keyframe = std::make_unique<FixedScan>(scans[i], options);
    }
    if (progress) progress(i, poses[i]);
  }
  return poses;
}

}  // namespace voxeld
