#include "detector/box_fusion.h"

#include <algorithm>
#include <cmath>

#include "geometry/iou.h"

namespace voxeld {

PointCloud mirror_y(const PointCloud& points) {
  PointCloud out = points;
  out.col(1) = -out.col(1);
  return out;
}

Box3D mirror_y(const Box3D& box) {
  Box3D b = box;
  b.y = -box.y;
  b.heading = wrap_angle(-box.heading);
  return b;
}

std::vector<ScoredBox> fuse_two_views(const std::vector<ScoredBox>& a, const std::vector<ScoredBox>& b,
                                      double match_iou) {
  // a's boxes claim partners highest score first; among b's, the best IoU wins.
  std::vector<size_t> order_a(a.size());
  for (size_t i = 0; i < a.size(); ++i) order_a[i] = i;
  std::stable_sort(order_a.begin(), order_a.end(), [&](size_t x, size_t y) { return a[x].score > a[y].score; });
  std::vector<bool> b_used(b.size(), false);
  std::vector<ScoredBox> fused;
  for (size_t i : order_a) {
    const ScoredBox& p = a[i];
    double best = match_iou;
    size_t match = b.size();
    for (size_t j = 0; j < b.size(); ++j) {
      if (b_used[j] || b[j].class_index != p.class_index) continue;
      const double dx = b[j].box.x - p.box.x, dy = b[j].box.y - p.box.y;
      if (dx * dx + dy * dy > 25.0) continue;  // 5 m apart: no car overlaps
      const double iou = bev_iou(p.box, b[j].box);
      if (iou >= best) best = iou, match = j;
    }
    if (match == b.size()) {
      fused.push_back({p.box, p.score / 2, p.class_index});
      continue;
    }
    b_used[match] = true;
    const ScoredBox& q = b[match];
    const double wa = p.score / (p.score + q.score), wb = 1 - wa;
    Box3D m;
    m.x = wa * p.box.x + wb * q.box.x, m.y = wa * p.box.y + wb * q.box.y, m.z = wa * p.box.z + wb * q.box.z;
    m.dx = wa * p.box.dx + wb * q.box.dx, m.dy = wa * p.box.dy + wb * q.box.dy, m.dz = wa * p.box.dz + wb * q.box.dz;
    // q's heading brought within a quarter turn of p's (a box is the same box turned by pi), then averaged.
    double dh = wrap_angle(q.box.heading - p.box.heading);
    if (dh > M_PI / 2) dh -= M_PI;
    if (dh < -M_PI / 2) dh += M_PI;
    // The fused box points as the higher-scoring view says.
    m.heading = wrap_angle(p.score >= q.score ? p.box.heading + wb * dh : q.box.heading - wa * dh);
    fused.push_back({m, (p.score + q.score) / 2, p.class_index});
  }
  for (size_t j = 0; j < b.size(); ++j)
    if (!b_used[j]) fused.push_back({b[j].box, b[j].score / 2, b[j].class_index});
  std::stable_sort(fused.begin(), fused.end(),
                   [](const ScoredBox& x, const ScoredBox& y) { return x.score > y.score; });
  return fused;
}

}  // namespace voxeld
