// The translation unit that includes PCL's sample consensus (kept apart: PCL headers are heavy).
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/sample_consensus/ransac.h>
#include <pcl/sample_consensus/sac_model_plane.h>

#include <cmath>
#include <limits>

#include "common/error.h"
#include "sim/ground.h"

namespace voxeld::sim {

int GroundEstimate::cell(double x, double y) const {
  const int ix = static_cast<int>(std::floor((x + kHalfExtent) / kCell));
  const int iy = static_cast<int>(std::floor((y + kHalfExtent) / kCell));
  if (ix < 0 || iy < 0 || ix >= kCells || iy >= kCells) return -1;
  return iy * kCells + ix;
}

GroundEstimate GroundEstimate::fit(const PointCloud& points) {
  // Candidates: points below the sensor by more than a metre within 40 m (the sensor is 1.73 m up on KITTI's car).
  pcl::PointCloud<pcl::PointXYZ>::Ptr low(new pcl::PointCloud<pcl::PointXYZ>);
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const float x = points(i, 0), y = points(i, 1), z = points(i, 2);
    if (z < -1.0f && z > -3.0f && x * x + y * y < 1600.0f && x * x + y * y > 9.0f) low->push_back({x, y, z});
  }
  if (low->size() < 200) {
    throw invalid_input("ground estimate: only " + std::to_string(low->size()) +
                        " points lie 1-3 m under the sensor within 40 m; not a road scan");
  }
  pcl::SampleConsensusModelPlane<pcl::PointXYZ>::Ptr model(new pcl::SampleConsensusModelPlane<pcl::PointXYZ>(low));
  pcl::RandomSampleConsensus<pcl::PointXYZ> ransac(model, 0.12);
  ransac.setMaxIterations(200);
  ransac.setProbability(0.999);
  if (!ransac.computeModel()) throw invalid_input("ground estimate: RANSAC found no plane");
  Eigen::VectorXf c;
  ransac.getModelCoefficients(c);  // a x + b y + c z + d = 0
  if (std::abs(c[2]) < 0.9f * c.head<3>().norm()) throw invalid_input("ground estimate: the best plane is not level");
  GroundEstimate g;
  g.plane_ = Eigen::Vector3d(-c[0] / c[2], -c[1] / c[2], -c[3] / c[2]);

  std::vector<double> sum(kCells * kCells, 0.0);
  std::vector<int> count(kCells * kCells, 0);
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const double x = points(i, 0), y = points(i, 1), z = points(i, 2);
    const int k = g.cell(x, y);
    if (k < 0) continue;
    const double plane_z = g.plane_.x() * x + g.plane_.y() * y + g.plane_.z();
    if (std::abs(z - plane_z) > 0.25) continue;
    sum[static_cast<size_t>(k)] += z, ++count[static_cast<size_t>(k)];
  }
  g.cell_height_.assign(static_cast<size_t>(kCells * kCells), std::numeric_limits<float>::quiet_NaN());
  for (size_t k = 0; k < sum.size(); ++k) {
    if (count[k] >= 3) g.cell_height_[k] = static_cast<float>(sum[k] / count[k]);
  }
  return g;
}

double GroundEstimate::height(double x, double y) const {
  const int k = cell(x, y);
  if (k >= 0 && !std::isnan(cell_height_[static_cast<size_t>(k)])) return cell_height_[static_cast<size_t>(k)];
  return plane_.x() * x + plane_.y() * y + plane_.z();
}

bool GroundEstimate::observed(double x, double y) const {
  const int k = cell(x, y);
  return k >= 0 && !std::isnan(cell_height_[static_cast<size_t>(k)]);
}

}  // namespace voxeld::sim
