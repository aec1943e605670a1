#include "track/tracker.h"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <tuple>

#include "common/assignment.h"
#include "common/error.h"
#include "geometry/iou.h"

namespace voxeld {
namespace {

using State = Eigen::Matrix<double, 11, 1>;
using StateCov = Eigen::Matrix<double, 11, 11>;
using Measurement = Eigen::Matrix<double, 7, 1>;
using MeasurementCov = Eigen::Matrix<double, 7, 7>;
using Observation = Eigen::Matrix<double, 7, 11>;

constexpr double kPi = 3.14159265358979323846;

double yaw_of(const Eigen::Isometry3d& pose) {
  return std::atan2(pose.linear()(1, 0), pose.linear()(0, 0));
}

Observation observation() {
  Observation h = Observation::Zero();
  h.leftCols<7>().setIdentity();
  return h;
}

MeasurementCov measurement_noise(const TrackerOptions& o) {
  Measurement d;
  d << o.measurement_position, o.measurement_position, o.measurement_height, o.measurement_heading, o.measurement_size,
      o.measurement_size, o.measurement_size;
  return d.cwiseAbs2().asDiagonal();
}

// A detection in the world frame, [x, y, z, heading, l, w, h].
Measurement measure(const Detection& d, const Eigen::Isometry3d& to_world) {
  const Eigen::Vector3d c = to_world * Eigen::Vector3d(d.box.x, d.box.y, d.box.z);
  Measurement z;
  z << c.x(), c.y(), c.z(), wrap_angle(d.box.heading + yaw_of(to_world)), d.box.dx, d.box.dy, d.box.dz;
  return z;
}

// The innovation z - Hx, the detection's heading taken modulo pi nearest the track's.
Measurement innovation(const Measurement& z, const State& x) {
  Measurement y = z - x.head<7>();
  double dh = wrap_angle(z(3) - x(3));
  if (dh > kPi / 2) dh -= kPi;
  if (dh < -kPi / 2) dh += kPi;
  y(3) = dh;
  return y;
}

// Least-cost pairs among the allowed ones (allowed[i][j]); the problem split into the connected groups of allowed
// pairs, so a scan of 100 objects solves many small assignments instead of one 100 x 100.
std::vector<std::pair<int, int>> gated_assignment(const std::vector<std::vector<double>>& cost,
                                                  const std::vector<std::vector<char>>& allowed) {
  const int rows = static_cast<int>(cost.size());
  const int cols = rows == 0 ? 0 : static_cast<int>(cost[0].size());
  std::vector<int> parent(static_cast<size_t>(rows + cols));
  std::iota(parent.begin(), parent.end(), 0);
  const auto find = [&](int a) {
    while (parent[static_cast<size_t>(a)] != a)
      a = parent[static_cast<size_t>(a)] = parent[static_cast<size_t>(parent[static_cast<size_t>(a)])];
    return a;
  };
  for (int i = 0; i < rows; ++i)
    for (int j = 0; j < cols; ++j)
      if (allowed[static_cast<size_t>(i)][static_cast<size_t>(j)])
        parent[static_cast<size_t>(find(i))] = find(rows + j);
  std::vector<std::vector<int>> group_rows(static_cast<size_t>(rows + cols)),
      group_cols(static_cast<size_t>(rows + cols));
  for (int i = 0; i < rows; ++i) group_rows[static_cast<size_t>(find(i))].push_back(i);
  for (int j = 0; j < cols; ++j) group_cols[static_cast<size_t>(find(rows + j))].push_back(j);
  std::vector<std::pair<int, int>> out;
  constexpr double kBlocked = 1e9;
  for (size_t g = 0; g < group_rows.size(); ++g) {
    const auto& r = group_rows[g];
    const auto& c = group_cols[g];
    if (r.empty() || c.empty()) continue;
    std::vector<std::vector<double>> sub(r.size(), std::vector<double>(c.size(), kBlocked));
    for (size_t a = 0; a < r.size(); ++a)
      for (size_t b = 0; b < c.size(); ++b)
        if (allowed[static_cast<size_t>(r[a])][static_cast<size_t>(c[b])])
          sub[a][b] = cost[static_cast<size_t>(r[a])][static_cast<size_t>(c[b])];
    for (const auto& [a, b] : min_cost_assignment(sub))
      if (allowed[static_cast<size_t>(r[static_cast<size_t>(a)])][static_cast<size_t>(c[static_cast<size_t>(b)])])
        out.emplace_back(r[static_cast<size_t>(a)], c[static_cast<size_t>(b)]);
  }
  return out;
}

}  // namespace

void TrackerOptions::validate() const {
  if (association != "mahalanobis" && association != "iou" && association != "distance" && association != "none")
    throw invalid_input("tracker: association '" + association + "': use mahalanobis, iou, distance or none");
  const auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) throw invalid_input(std::string("tracker: ") + name + " must be > 0");
  };
  positive(max_mahalanobis, "max_mahalanobis");
  positive(max_distance, "max_distance");
  positive(default_dt, "default_dt");
  for (double v : {measurement_position, measurement_height, measurement_heading, measurement_size, acceleration,
                   yaw_acceleration, size_drift, initial_speed, initial_yaw_rate})
    positive(v, "noise");
  if (!(min_iou >= 0 && min_iou < 1)) throw invalid_input("tracker: min_iou must be in [0, 1)");
  if (max_misses < 0 || max_misses > 1000) throw invalid_input("tracker: max_misses must be in 0 .. 1000");
  if (min_hits < 1 || min_hits > 1000) throw invalid_input("tracker: min_hits must be in 1 .. 1000");
  if (max_tracks < 1 || max_tracks > 100000) throw invalid_input("tracker: max_tracks must be in 1 .. 100000");
  if (!std::isfinite(min_score) || !std::isfinite(birth_score)) throw invalid_input("tracker: scores must be finite");
}

Tracker::Tracker(TrackerOptions options) : options_(std::move(options)) {
  options_.validate();
}

Box3D track_box(const Track& t, const Eigen::Isometry3d& pose) {
  const Eigen::Vector3d c = pose.inverse() * Eigen::Vector3d(t.state(0), t.state(1), t.state(2));
  return {c.x(), c.y(), c.z(), t.state(4), t.state(5), t.state(6), wrap_angle(t.state(3) - yaw_of(pose))};
}

void Tracker::predict(double dt) {
  StateCov f = StateCov::Identity();
  f(0, 7) = f(1, 8) = f(2, 9) = dt;
  f(3, 10) = dt;
  StateCov q = StateCov::Zero();
  const double a2 = options_.acceleration * options_.acceleration;
  const double w2 = options_.yaw_acceleration * options_.yaw_acceleration;
  const double dt2 = dt * dt, dt3 = dt2 * dt, dt4 = dt3 * dt;
  // White acceleration noise: position and velocity of each axis, heading and yaw rate.
  for (const auto& [p, v, s2] : {std::tuple<int, int, double>{0, 7, a2}, {1, 8, a2}, {2, 9, a2 / 4}, {3, 10, w2}}) {
    q(p, p) = s2 * dt4 / 4;
    q(p, v) = q(v, p) = s2 * dt3 / 2;
    q(v, v) = s2 * dt2;
  }
  for (int s = 4; s < 7; ++s) q(s, s) = options_.size_drift * options_.size_drift * dt;
  for (Track& t : tracks_) {
    t.state = f * t.state;
    t.state(3) = wrap_angle(t.state(3));
    t.covariance = f * t.covariance * f.transpose() + q;
  }
}

std::vector<std::pair<int, int>> Tracker::associate(const std::vector<Detection>& dets, const std::vector<int>& usable,
                                                    const Eigen::Isometry3d& to_world) const {
  enum class Mode { Mahalanobis, Iou, Distance };
  if (options_.association == "none") return {};
  const Mode mode = options_.association == "mahalanobis" ? Mode::Mahalanobis
                    : options_.association == "iou"       ? Mode::Iou
                                                          : Mode::Distance;
  const size_t n_tracks = tracks_.size();
  std::vector<std::vector<double>> cost(n_tracks, std::vector<double>(usable.size(), 0));
  std::vector<std::vector<char>> allowed(n_tracks, std::vector<char>(usable.size(), 0));
  const Observation h = observation();
  const MeasurementCov r = measurement_noise(options_);
  std::vector<Measurement> z(usable.size());
  for (size_t k = 0; k < usable.size(); ++k) z[k] = measure(dets[static_cast<size_t>(usable[k])], to_world);
  for (size_t i = 0; i < n_tracks; ++i) {
    const Track& t = tracks_[i];
    Eigen::LLT<MeasurementCov> s;
    double reach2 = 0;  // squared ground distance past which no detection can pass the gate
    Box3D predicted;
    if (mode == Mode::Mahalanobis) {
      const MeasurementCov cov = h * t.covariance * h.transpose() + r;
      s.compute(cov);
      // y' S^-1 y >= (dx, dy)' S_xy^-1 (dx, dy) >= |(dx, dy)|^2 / trace(S_xy): a cheap test first.
      reach2 = options_.max_mahalanobis * (cov(0, 0) + cov(1, 1));
    } else {
      predicted = track_box(t, to_world);
    }
    for (size_t k = 0; k < usable.size(); ++k) {
      const Detection& d = dets[static_cast<size_t>(usable[k])];
      if (d.class_index != t.class_index) continue;
      double c = 0;
      bool ok = false;
      if (mode == Mode::Mahalanobis) {
        const double dx = z[k](0) - t.state(0), dy = z[k](1) - t.state(1);
        if (dx * dx + dy * dy > reach2) continue;
        c = s.matrixL().solve(innovation(z[k], t.state)).squaredNorm();
        ok = c <= options_.max_mahalanobis;
      } else if (mode == Mode::Iou) {
        const double iou = iou_3d(predicted, d.box);
        c = 1 - iou;
        ok = iou >= options_.min_iou && iou > 0;
      } else {
        c = std::hypot(predicted.x - d.box.x, predicted.y - d.box.y);
        ok = c <= options_.max_distance;
      }
      cost[i][k] = c;
      allowed[i][k] = ok ? 1 : 0;
    }
  }
  std::vector<std::pair<int, int>> pairs;
  for (const auto& [i, k] : gated_assignment(cost, allowed)) pairs.emplace_back(i, usable[static_cast<size_t>(k)]);
  return pairs;
}

void Tracker::update_track(Track& t, const Detection& d, const Eigen::Isometry3d& to_world) {
  const Observation h = observation();
  const Measurement y = innovation(measure(d, to_world), t.state);
  const MeasurementCov s = h * t.covariance * h.transpose() + measurement_noise(options_);
  const Eigen::Matrix<double, 11, 7> k = t.covariance * h.transpose() * s.inverse();
  t.state += k * y;
  t.state(3) = wrap_angle(t.state(3));
  // Joseph form: the covariance stays symmetric and positive.
  const StateCov ikh = StateCov::Identity() - k * h;
  t.covariance = ikh * t.covariance * ikh.transpose() + k * measurement_noise(options_) * k.transpose();
  t.score = (t.score * static_cast<float>(t.hits) + d.score) / static_cast<float>(t.hits + 1);
  ++t.hits;
  t.misses = 0;
}

Track Tracker::new_track(const Detection& d, const Eigen::Isometry3d& to_world) {
  Track t;
  t.id = next_id_++;
  t.class_index = d.class_index;
  t.label = d.label;
  t.state.setZero();
  t.state.head<7>() = measure(d, to_world);
  t.covariance.setZero();
  t.covariance.topLeftCorner<7, 7>() = measurement_noise(options_);
  const double v2 = options_.initial_speed * options_.initial_speed;
  t.covariance(7, 7) = t.covariance(8, 8) = v2;
  t.covariance(9, 9) = v2 / 100;  // cars and people rarely climb fast
  t.covariance(10, 10) = options_.initial_yaw_rate * options_.initial_yaw_rate;
  t.age = 1;
  t.hits = 1;
  t.score = d.score;
  t.confirmed = options_.min_hits <= 1;
  return t;
}

std::vector<TrackedDetection> Tracker::update(const std::vector<Detection>& detections, std::optional<double> timestamp,
                                              const std::optional<Eigen::Isometry3d>& pose) {
  if (timestamp && !std::isfinite(*timestamp)) throw invalid_input("tracker: timestamp must be a finite number");
  if (timestamp && last_timestamp_ && *timestamp <= *last_timestamp_)
    throw invalid_input("tracker: timestamp " + std::to_string(*timestamp) + " is not after the previous scan's (" +
                        std::to_string(*last_timestamp_) + "): scans must come in order");
  const double dt = timestamp && last_timestamp_ ? *timestamp - *last_timestamp_ : options_.default_dt;
  if (timestamp) last_timestamp_ = timestamp;
  const Eigen::Isometry3d to_world = pose.value_or(Eigen::Isometry3d::Identity());
  if (scans_ > 0) predict(dt);
  ++scans_;
  for (Track& t : tracks_) ++t.age;

  std::vector<int> usable;
  for (size_t i = 0; i < detections.size(); ++i)
    if (detections[i].score >= options_.min_score) usable.push_back(static_cast<int>(i));
  const std::vector<std::pair<int, int>> pairs = associate(detections, usable, to_world);

  std::vector<int> track_of(detections.size(), -1);  // index into tracks_
  std::vector<char> matched(tracks_.size(), 0);
  for (const auto& [ti, di] : pairs) {
    update_track(tracks_[static_cast<size_t>(ti)], detections[static_cast<size_t>(di)], to_world);
    matched[static_cast<size_t>(ti)] = 1;
    track_of[static_cast<size_t>(di)] = ti;
  }
  for (size_t i = 0; i < tracks_.size(); ++i)
    if (!matched[i]) ++tracks_[i].misses;
  for (int di : usable) {
    const Detection& d = detections[static_cast<size_t>(di)];
    if (track_of[static_cast<size_t>(di)] >= 0 || d.score < options_.birth_score) continue;
    track_of[static_cast<size_t>(di)] = static_cast<int>(tracks_.size());
    tracks_.push_back(new_track(d, to_world));
  }
  for (Track& t : tracks_) t.confirmed = t.confirmed || t.hits >= options_.min_hits;

  std::vector<TrackedDetection> out(detections.size());
  const Eigen::Matrix3d to_sensor = to_world.linear().transpose();
  for (size_t i = 0; i < detections.size(); ++i) {
    out[i].detection = detections[i];
    if (track_of[i] < 0) continue;
    const Track& t = tracks_[static_cast<size_t>(track_of[i])];
    out[i].track_id = t.id;
    out[i].velocity = to_sensor * Eigen::Vector3d(t.state(7), t.state(8), t.state(9));
    out[i].age = t.age;
    out[i].hits = t.hits;
    out[i].confirmed = t.confirmed;
  }
  // Death, and the bound on live tracks (unconfirmed and low-scoring ones leave first).
  tracks_.erase(
      std::remove_if(tracks_.begin(), tracks_.end(), [&](const Track& t) { return t.misses > options_.max_misses; }),
      tracks_.end());
  if (tracks_.size() > options_.max_tracks) {
    std::stable_sort(tracks_.begin(), tracks_.end(), [](const Track& a, const Track& b) {
      return a.confirmed != b.confirmed ? a.confirmed : a.score > b.score;
    });
    tracks_.resize(options_.max_tracks);
  }
  return out;
}

size_t Tracker::state_bytes() const {
  size_t bytes = sizeof(*this) + tracks_.capacity() * sizeof(Track);
  for (const Track& t : tracks_) bytes += t.label.capacity();
  return bytes;
}

}  // namespace voxeld
