// A synthetic street scene for SynthKITTI: ground with a gentle slope, a road with curbs and sidewalks,
// buildings, walls, poles, trees and bushes, and the labelled objects (cars of several shapes, vans, trucks,
// pedestrians, cyclists) built from several primitives each, placed so that none overlap.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "geometry/box3d.h"
#include "sim/rng.h"

namespace voxeld::sim {

// How a surface returns the laser: albedo scales reflectance; glass mostly lets the beam through.
struct Material {
  double albedo = 0.3;
  double pass_through = 0.0;  // probability that the beam goes through (glass, foliage)
  double glossiness = 1.0;    // exponent on cos(incidence): 1 diffuse, higher for clear-coated paint
};

enum class Shape { Box, Cylinder, Sphere };

// Box: half extents along its own x (yaw direction), y, z. Cylinder: vertical axis, radius = half.x,
// half height = half.z. Sphere: radius = half.x. All in the LiDAR frame.
struct Primitive {
  Shape shape = Shape::Box;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  Eigen::Vector3d half = Eigen::Vector3d::Ones();
  double yaw = 0;
  Material material;
  int object = -1;                 // index into Scene::objects, -1 for background
  double bounding_radius() const;  // in the ground plane
};

struct SceneObject {
  std::string type;  // KITTI class name
  Box3D box;         // the label box, LiDAR frame
};

struct Ground {
  double z0 = -1.73;  // height under the sensor
  double slope_x = 0, slope_y = 0;
  double height(double x, double y) const { return z0 + slope_x * x + slope_y * y; }
  Eigen::Vector3d normal() const { return Eigen::Vector3d(-slope_x, -slope_y, 1.0).normalized(); }
};

struct Road {
  double heading = 0;     // direction of the road in the ground plane
  double offset = 0;      // signed distance of the sensor from the road's centre line (metres, to its left)
  double half_width = 4;  // kerb to kerb / 2
  double sidewalk = 3;    // width of each sidewalk
  double asphalt = 0.33;  // albedo of the road surface
  // Distance from the centre line, positive to the left of the road's direction.
  double lateral(double x, double y) const;
  double along(double x, double y) const;
};

struct Scene {
  Ground ground;
  bool has_ground = true;  // false: rays meet only the primitives (objects to insert into a real scan)
  Road road;
  std::vector<Primitive> primitives;
  std::vector<SceneObject> objects;
};

struct SceneOptions {
  double extent = 80.0;  // metres around the sensor filled with content
  // Extra turn of the road against the sensor's heading, U[-road_turn, road_turn] radians on top of KITTI's
  // N(0, 0.12): 0 keeps the drive-along-the-road scenes; > 0 makes scenes where the car crosses or turns into a road,
  // a held-out set for what the global rotation augmentation is meant to cover.
  double road_turn = 0.0;
};

Scene generate_scene(Rng& rng, const SceneOptions& options = {});

// One labelled object before it is placed: its kind (sedan, hatchback, suv for a Car; else the type), its KITTI
// type and its label box's length, width and height.
struct ObjectShape {
  std::string kind, type;
  double length = 0, width = 0, height = 0;
};
// A random shape of a KITTI type: Car (sedan, hatchback or SUV), Van, Truck, Pedestrian or Cyclist, sized as
// SynthKITTI sizes them. Throws std::invalid_argument for another type.
ObjectShape draw_object_shape(Rng& rng, const std::string& type);
// Adds the object's primitives (body, glass, wheels, ...) and its label to the scene, standing on base_z at (x, y)
// with heading yaw (LiDAR frame); returns its index in scene.objects. No collision test: the caller places it.
int add_object(Scene& scene, Rng& rng, const ObjectShape& shape, double x, double y, double base_z, double yaw);

}  // namespace voxeld::sim
