// The tracker (model/track): one id a moving object, its velocity, misses, ego-motion, classes and bounds.
#include "track/tracker.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "common/error.h"

namespace voxeld {
namespace {

Detection car(double x, double y, double heading = 0, float score = 0.9f) {
  return {{x, y, -1.0, 4.2, 1.8, 1.6, heading}, 0, "Car", score};
}

TEST(Tracker, OneIdAndTheVelocityOfACarMovingAtConstantSpeed) {
  Tracker tracker;
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 0.05);
  int id = -1;
  TrackedDetection last;
  for (int k = 0; k < 20; ++k) {
    const auto out = tracker.update({car(5 + 1.0 * k + noise(rng), 2 + 0.5 * k + noise(rng))}, 0.1 * k);
    ASSERT_EQ(out.size(), 1u);
    if (k == 0) id = out[0].track_id;
    EXPECT_EQ(out[0].track_id, id) << "scan " << k;
    last = out[0];
  }
  // 1 m and 0.5 m a scan at 10 Hz: 10 and 5 m/s.
  EXPECT_NEAR(last.velocity.x(), 10.0, 0.5);
  EXPECT_NEAR(last.velocity.y(), 5.0, 0.5);
  EXPECT_NEAR(last.velocity.z(), 0.0, 0.3);
  EXPECT_EQ(last.hits, 20);
  EXPECT_EQ(last.age, 20);
  EXPECT_TRUE(last.confirmed);
}

TEST(Tracker, TwoCarsSideBySideKeepTheirIdsAndAFlippedHeadingIsTheSameCar) {
  Tracker tracker;
  std::vector<int> ids;
  for (int k = 0; k < 15; ++k) {
    // Two cars 3 m apart driving the same way; the detector flips the second one's heading now and then.
    const double flip = k % 4 == 1 ? 3.14159265358979 : 0.0;
    const auto out = tracker.update({car(10 + 1.5 * k, 0), car(10 + 1.5 * k, 3, flip)}, 0.1 * k);
    if (k == 0) ids = {out[0].track_id, out[1].track_id};
    EXPECT_EQ(out[0].track_id, ids[0]) << "scan " << k;
    EXPECT_EQ(out[1].track_id, ids[1]) << "scan " << k;
  }
  EXPECT_NE(ids[0], ids[1]);
  EXPECT_EQ(tracker.tracks().size(), 2u);
}

TEST(Tracker, ATrackOutlivesItsMissesAndThenEnds) {
  TrackerOptions o;
  o.max_misses = 2;
  Tracker tracker(o);
  const int id = tracker.update({car(10, 0)}, 0.0)[0].track_id;
  tracker.update({car(11, 0)}, 0.1);
  tracker.update({}, 0.2);
  tracker.update({}, 0.3);
  // Two scans missed: predicted on, found again with its id.
  EXPECT_EQ(tracker.update({car(14, 0)}, 0.4)[0].track_id, id);
  for (double t : {0.5, 0.6, 0.7}) tracker.update({}, t);
  EXPECT_TRUE(tracker.tracks().empty()) << "three misses end it";
  EXPECT_NE(tracker.update({car(18, 0)}, 0.8)[0].track_id, id);
}

TEST(Tracker, PosesGiveVelocityOverTheGroundInTheScansFrame) {
  // A parked car seen from a sensor driving at 10 m/s along x: in the sensor's frame it comes 1 m nearer a scan.
  Tracker with_pose, without_pose;
  TrackedDetection a, b;
  for (int k = 0; k < 15; ++k) {
    Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
    pose.translation() = Eigen::Vector3d(1.0 * k, 0, 0);
    const Detection seen = car(30 - 1.0 * k, 4);
    a = with_pose.update({seen}, 0.1 * k, pose)[0];
    b = without_pose.update({seen}, 0.1 * k)[0];
  }
  EXPECT_NEAR(a.velocity.norm(), 0.0, 0.3) << "parked";
  EXPECT_NEAR(b.velocity.x(), -10.0, 0.5) << "relative to the sensor";
  // A pose turned 90 degrees: the ground velocity is given in the scan's own axes.
  Tracker turned;
  TrackedDetection c;
  for (int k = 0; k < 15; ++k) {
    Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
    pose.linear() = Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    // The car moves along world x at 5 m/s; in the turned scan frame that is along -y.
    const Eigen::Vector3d world(10 + 0.5 * k, 0, -1);
    const Eigen::Vector3d local = pose.inverse() * world;
    c = turned.update({car(local.x(), local.y(), -M_PI / 2)}, 0.1 * k, pose)[0];
  }
  EXPECT_NEAR(c.velocity.x(), 0.0, 0.3);
  EXPECT_NEAR(c.velocity.y(), -5.0, 0.3);
}

TEST(Tracker, ClassesScoresAndBounds) {
  TrackerOptions o;
  o.birth_score = 0.5;
  o.min_hits = 2;
  o.max_tracks = 3;
  Tracker tracker(o);
  Detection person = car(10, 0);
  person.class_index = 1;
  person.label = "Pedestrian";
  person.box.dx = person.box.dy = 0.6;
  const auto first = tracker.update({car(10, 0), person, car(40, 0, 0, 0.3f)}, 0.0);
  EXPECT_NE(first[0].track_id, first[1].track_id) << "a pedestrian is never the car's track";
  EXPECT_EQ(first[2].track_id, -1) << "below birth_score: no track";
  EXPECT_FALSE(first[0].confirmed) << "one hit of two";
  const auto second = tracker.update({car(10.5, 0), person}, 0.1);
  EXPECT_EQ(second[0].track_id, first[0].track_id);
  EXPECT_TRUE(second[0].confirmed);
  std::vector<Detection> crowd;
  for (int i = 0; i < 10; ++i) crowd.push_back(car(5 + 10.0 * i, 20));
  tracker.update(crowd, 0.2);
  EXPECT_LE(tracker.tracks().size(), 3u);
  EXPECT_GT(tracker.state_bytes(), 0u);
  EXPECT_THROW(tracker.update({}, 0.2), Error) << "a timestamp that does not increase";
  TrackerOptions bad;
  bad.association = "nearest";
  EXPECT_THROW(Tracker{bad}, Error);
}

TEST(Tracker, EveryAssociationKeepsOneIdOnASlowCar) {
  for (const char* association : {"mahalanobis", "iou", "distance"}) {
    TrackerOptions o;
    o.association = association;
    Tracker tracker(o);
    int id = -1;
    for (int k = 0; k < 10; ++k) {
      const int got = tracker.update({car(10 + 0.3 * k, 0)}, 0.1 * k)[0].track_id;
      if (k == 0) id = got;
      EXPECT_EQ(got, id) << association << " scan " << k;
    }
  }
}

}  // namespace
}  // namespace voxeld
