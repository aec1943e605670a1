#include "sim/scene.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "geometry/iou.h"

namespace voxeld::sim {

double Primitive::bounding_radius() const {
  switch (shape) {
    case Shape::Box: return std::hypot(half.x(), half.y());
    case Shape::Cylinder:
    case Shape::Sphere: return half.x();
  }
  return half.norm();
}

double Road::lateral(double x, double y) const {
  return -std::sin(heading) * x + std::cos(heading) * y + offset;
}
double Road::along(double x, double y) const {
  return std::cos(heading) * x + std::sin(heading) * y;
}

namespace {

// Parts of an object in its own frame: x along its heading, y to its left, z up from the ground.
struct Part {
  Shape shape;
  double x0, x1, y0, y1, z0, z1;  // extent (for a sphere/cylinder the bounding box of it)
  Material material;
};

struct Builder {
  Scene& scene;
  Rng& rng;
  std::vector<Rect2D> occupied;  // BEV footprints already taken (with margins)

  // Road frame (u along the road, v to its left) -> LiDAR frame.
  Eigen::Vector2d world(double u, double v) const {
    const double c = std::cos(scene.road.heading), s = std::sin(scene.road.heading);
    const double w = v - scene.road.offset;
    return {c * u - s * w, s * u + c * w};
  }

  bool free(const Rect2D& footprint) const {
    for (const Rect2D& r : occupied) {
      if (rotated_intersection_area(r, footprint) > 0) return false;
    }
    return true;
  }

  void add_primitive(Shape shape, const Eigen::Vector3d& centre, const Eigen::Vector3d& half, double yaw,
                     Material material, int object) {
    scene.primitives.push_back({shape, centre, half, yaw, material, object});
  }

  // Places parts given in the object's frame at (x, y) on the ground with heading `yaw`.
  void add_parts(const std::vector<Part>& parts, double x, double y, double base_z, double yaw, int object) {
    const double c = std::cos(yaw), s = std::sin(yaw);
    for (const Part& p : parts) {
      const double lx = (p.x0 + p.x1) / 2, ly = (p.y0 + p.y1) / 2;
      const Eigen::Vector3d centre(x + c * lx - s * ly, y + s * lx + c * ly, base_z + (p.z0 + p.z1) / 2);
      Eigen::Vector3d half((p.x1 - p.x0) / 2, (p.y1 - p.y0) / 2, (p.z1 - p.z0) / 2);
      if (p.shape == Shape::Sphere) half = Eigen::Vector3d::Constant(half.x());
      add_primitive(p.shape, centre, half, yaw, p.material, object);
    }
  }

  Material paint() {
    // Car paints from black (0.05) to white (0.5); dark cars are common.
    return {rng.chance(0.35) ? rng.uniform(0.03, 0.12) : rng.uniform(0.12, 0.5), 0.0, 2.0};
  }

  std::vector<Part> wheels(double length, double width, double radius, double inset) {
    const Material rubber{0.06, 0.0};
    std::vector<Part> out;
    for (double sx : {1.0, -1.0})
      for (double sy : {1.0, -1.0}) {
        const double cx = sx * (length / 2 - inset), cy = sy * (width / 2 - 0.13);
        out.push_back({Shape::Box, cx - radius, cx + radius, cy - 0.11, cy + 0.11, 0, 2 * radius, rubber});
      }
    return out;
  }

  // A car-like vehicle: lower body, cabin with glass, roof, wheels, plates. Returns its label size.
  std::vector<Part> vehicle_parts(const std::string& kind, double L, double W, double H) {
    const Material body = paint(), glass{0.08, 0.3, 3.0}, plate{0.9, 0.0}, dark{0.05, 0.0};
    std::vector<Part> parts;
    const double hw = W / 2;
    if (kind == "Truck") {
      parts.push_back({Shape::Box, 0.28 * L, L / 2, -hw, hw, 0.45, 0.8 * H, body});  // cab
      parts.push_back({Shape::Box, 0.3 * L, L / 2 - 0.05, -hw + 0.1, hw - 0.1, 0.8 * H, 0.9 * H, glass});
      parts.push_back({Shape::Box, -L / 2, 0.26 * L, -hw, hw, 0.95, H, {rng.uniform(0.2, 0.6), 0.0}});  // cargo
      parts.push_back({Shape::Box, -L / 2, L / 2, -hw + 0.2, hw - 0.2, 0.4, 0.95, dark});               // chassis
      for (const Part& w : wheels(L, W, 0.5, 1.0)) parts.push_back(w);
      return parts;
    }
    double body_top = 0.95, body_bottom = 0.28, cabin_back = -0.30, cabin_front = 0.18;
    if (kind == "hatchback") cabin_back = -0.45;
    if (kind == "suv") body_top = 1.1, body_bottom = 0.35, cabin_back = -0.45, cabin_front = 0.15;
    if (kind == "Van") body_top = 1.05, body_bottom = 0.3, cabin_back = -0.5, cabin_front = 0.28;
    parts.push_back({Shape::Box, -L / 2, L / 2, -hw, hw, body_bottom, body_top, body});
    const double cb = cabin_back * L, cf = cabin_front * L;
    // Pillars and glass: the glass lets part of the beam into the cabin, as real windows do.
    parts.push_back({Shape::Box, cb, cf, -hw + 0.08, hw - 0.08, body_top, H - 0.06, glass});
    parts.push_back({Shape::Box, cb, cf, -hw + 0.1, hw - 0.1, H - 0.06, H, body});             // roof
    if (kind == "Van") parts.push_back({Shape::Box, -L / 2, cb, -hw, hw, body_top, H, body});  // van body
    parts.push_back({Shape::Box, L / 2 - 0.02, L / 2 + 0.01, -0.26, 0.26, 0.38, 0.5, plate});
    parts.push_back({Shape::Box, -L / 2 - 0.01, -L / 2 + 0.02, -0.26, 0.26, 0.45, 0.57, plate});
    for (const Part& w : wheels(L, W, 0.31, 0.75)) parts.push_back(w);
    return parts;
  }

  std::vector<Part> pedestrian_parts(double H) {
    const Material cloth{rng.uniform(0.1, 0.45), 0.0}, skin{0.3, 0.0};
    const double head = 0.11;
    return {{Shape::Box, -0.1, 0.1, -0.16, 0.16, 0.0, 0.48 * H, cloth},
            {Shape::Box, -0.12, 0.12, -0.23, 0.23, 0.48 * H, H - 2 * head - 0.04, cloth},
            {Shape::Sphere, -head, head, -head, head, H - 2 * head, H, skin}};
  }

  std::vector<Part> cyclist_parts(double L, double H) {
    const Material frame{rng.uniform(0.2, 0.6), 0.0}, cloth{rng.uniform(0.1, 0.45), 0.0}, rubber{0.06, 0.0};
    const double wheel = 0.34, axle = L / 2 - wheel;
    return {{Shape::Box, axle - wheel, axle + wheel, -0.03, 0.03, 0, 2 * wheel, rubber},
            {Shape::Box, -axle - wheel, -axle + wheel, -0.03, 0.03, 0, 2 * wheel, rubber},
            {Shape::Box, -axle, axle, -0.04, 0.04, 0.35, 0.9, frame},
            {Shape::Box, -0.3, 0.05, -0.16, 0.16, 0.5, 0.95, cloth},
            {Shape::Box, -0.25, 0.15, -0.21, 0.21, 0.95, H - 0.26, cloth},
            {Shape::Sphere, -0.11, 0.11, -0.11, 0.11, H - 0.22, H, {0.3, 0.0}}};
  }

  // Places a labelled object if its footprint is free. (u, v) in the road frame, yaw relative to the road.
  bool place_object(const std::string& type, const std::vector<Part>& parts, double u, double v, double yaw_road,
                    double L, double W, double H, double margin, double base_lift = 0) {
    const Eigen::Vector2d p = world(u, v);
    const double yaw = wrap_angle(scene.road.heading + yaw_road);
    // Keep clear of the sensor's own vehicle.
    if (std::hypot(p.x(), p.y()) < 3.5) return false;
    const Rect2D footprint{p.x(), p.y(), L + 2 * margin, W + 2 * margin, yaw};
    if (!free(footprint)) return false;
    occupied.push_back(footprint);
    const int index = static_cast<int>(scene.objects.size());
    const double base = scene.ground.height(p.x(), p.y()) + base_lift;
    scene.objects.push_back({type, Box3D{p.x(), p.y(), base + H / 2, L, W, H, yaw}});
    add_parts(parts, p.x(), p.y(), base, yaw, index);
    return true;
  }

  // The parts of a drawn shape, in the object's frame. Annotators' boxes hold mirrors and rounded corners: a
  // vehicle's body sits a few centimetres inside its label.
  std::vector<Part> parts_of(const ObjectShape& shape) {
    if (shape.type == "Pedestrian") return pedestrian_parts(shape.height);
    if (shape.type == "Cyclist") return cyclist_parts(shape.length, shape.height);
    const double slack = rng.uniform(0.04, 0.12);
    return vehicle_parts(shape.kind, shape.length - 2 * slack, shape.width - 2 * slack, shape.height - slack / 2);
  }

  bool place_vehicle(double u, double v, double yaw_road) {
    const double pick = rng.uniform();
    const ObjectShape shape = draw_object_shape(rng, pick < 0.87 ? "Car" : (pick < 0.96 ? "Van" : "Truck"));
    return place_object(shape.type, parts_of(shape), u, v, yaw_road, shape.length, shape.width, shape.height, 0.25);
  }

  void add_static_box(double u, double v, double length, double width, double z0, double z1, double yaw_road,
                      Material m, bool occupy = true) {
    const Eigen::Vector2d p = world(u, v);
    const double yaw = scene.road.heading + yaw_road;
    const double base = scene.ground.height(p.x(), p.y());
    if (occupy) occupied.push_back({p.x(), p.y(), length, width, yaw});
    add_primitive(Shape::Box, {p.x(), p.y(), base + (z0 + z1) / 2}, {length / 2, width / 2, (z1 - z0) / 2}, yaw, m, -1);
  }

  void add_pole(double u, double v, double radius, double height, Material m) {
    const Eigen::Vector2d p = world(u, v);
    const Rect2D footprint{p.x(), p.y(), 2 * radius + 0.4, 2 * radius + 0.4, 0};
    if (!free(footprint)) return;
    occupied.push_back(footprint);
    const double base = scene.ground.height(p.x(), p.y());
    add_primitive(Shape::Cylinder, {p.x(), p.y(), base + height / 2}, {radius, radius, height / 2}, 0, m, -1);
  }

  void add_tree(double u, double v) {
    const Eigen::Vector2d p = world(u, v);
    const double trunk_h = rng.uniform(1.8, 3.2), crown = rng.uniform(1.2, 2.8);
    const Rect2D footprint{p.x(), p.y(), 1.2, 1.2, 0};
    if (!free(footprint)) return;
    occupied.push_back(footprint);
    const double base = scene.ground.height(p.x(), p.y());
    add_primitive(Shape::Cylinder, {p.x(), p.y(), base + trunk_h / 2}, {rng.uniform(0.12, 0.3), 0, trunk_h / 2}, 0,
                  {0.3, 0.0}, -1);
    scene.primitives.back().half.y() = scene.primitives.back().half.x();
    // Foliage: a sphere the beam partly passes through.
    add_primitive(Shape::Sphere, {p.x(), p.y(), base + trunk_h + crown * 0.8}, Eigen::Vector3d::Constant(crown), 0,
                  {rng.uniform(0.15, 0.55), 0.35}, -1);
  }

  void add_bush(double u, double v) {
    const Eigen::Vector2d p = world(u, v);
    const double r = rng.uniform(0.4, 1.1);
    const double base = scene.ground.height(p.x(), p.y());
    add_primitive(Shape::Sphere, {p.x(), p.y(), base + r * 0.6}, Eigen::Vector3d::Constant(r), 0,
                  {rng.uniform(0.15, 0.55), 0.25}, -1);
  }
};

}  // namespace

ObjectShape draw_object_shape(Rng& rng, const std::string& type) {
  ObjectShape s;
  s.type = s.kind = type;
  if (type == "Car") {
    // Label sizes as KITTI's annotators boxed its cars (278 cars of ../shared: length 3.98 +- 0.35 m, width
    // 1.62 +- 0.08, height 1.60 +- 0.18); the mix below averages 4.02 x 1.65 x 1.51.
    const double pick = rng.uniform() * 0.87;
    if (pick < 0.42)
      s.kind = "sedan", s.length = rng.uniform(3.8, 4.5), s.width = rng.uniform(1.56, 1.72),
      s.height = rng.uniform(1.38, 1.52);
    else if (pick < 0.7)
      s.kind = "hatchback", s.length = rng.uniform(3.3, 3.9), s.width = rng.uniform(1.52, 1.66),
      s.height = rng.uniform(1.42, 1.58);
    else
      s.kind = "suv", s.length = rng.uniform(4.1, 4.7), s.width = rng.uniform(1.66, 1.84),
      s.height = rng.uniform(1.62, 1.85);
  } else if (type == "Van") {
    s.length = rng.uniform(4.7, 5.6), s.width = rng.uniform(1.9, 2.05), s.height = rng.uniform(1.9, 2.3);
  } else if (type == "Truck") {
    s.length = rng.uniform(6.5, 10.0), s.width = rng.uniform(2.3, 2.5), s.height = rng.uniform(2.8, 3.5);
  } else if (type == "Pedestrian") {
    s.height = rng.uniform(1.5, 1.92), s.length = rng.uniform(0.5, 0.95), s.width = rng.uniform(0.5, 0.72);
  } else if (type == "Cyclist") {
    s.length = rng.uniform(1.55, 1.9), s.width = rng.uniform(0.5, 0.7), s.height = rng.uniform(1.6, 1.85);
  } else {
    throw std::invalid_argument("draw_object_shape: no simulated object of type '" + type + "'");
  }
  return s;
}

int add_object(Scene& scene, Rng& rng, const ObjectShape& shape, double x, double y, double base_z, double yaw) {
  Builder b{scene, rng, {}};
  const int index = static_cast<int>(scene.objects.size());
  yaw = wrap_angle(yaw);
  scene.objects.push_back(
      {shape.type, Box3D{x, y, base_z + shape.height / 2, shape.length, shape.width, shape.height, yaw}});
  b.add_parts(b.parts_of(shape), x, y, base_z, yaw, index);
  return index;
}

Scene generate_scene(Rng& rng, const SceneOptions& options) {
  Scene scene;
  scene.ground.z0 = -1.73 + rng.normal(0, 0.03);
  scene.ground.slope_x = rng.normal(0, 0.008);
  scene.ground.slope_y = rng.normal(0, 0.006);
  Road& road = scene.road;
  road.heading = rng.normal(0, 0.12);
  // Drawn only when asked for, so the default scenes stay the same for a seed.
  if (options.road_turn > 0)
    road.heading = wrap_angle(road.heading + rng.uniform(-options.road_turn, options.road_turn));
  road.half_width = rng.uniform(3.2, 7.0);
  road.sidewalk = rng.uniform(1.8, 4.5);
  road.asphalt = rng.uniform(0.3, 0.42);
  // The sensor's car drives in the right-hand lane.
  road.offset = -rng.uniform(0.3, 0.75) * road.half_width + rng.normal(0, 0.2);
  Builder b{scene, rng, {}};
  const double extent = options.extent;
  const double hw = road.half_width, sw = road.sidewalk;

  // The sensor's own car.
  b.occupied.push_back({0.0, 0.0, 6.0, 2.6, 0.0});

  // Sidewalks: raised 0.1-0.16 m, in 10 m segments so they follow the ground's slope; their faces are the kerbs.
  const double kerb = rng.uniform(0.1, 0.16);
  const Material pavement{rng.uniform(0.28, 0.4), 0.0};
  for (double side : {1.0, -1.0}) {
    for (double u = -extent; u < extent; u += 10.0) {
      b.add_static_box(u + 5, side * (hw + sw / 2), 10.0, sw, -0.3, kerb, 0, pavement, false);
    }
  }

  // Buildings, walls, vegetation or open ground behind each sidewalk.
  for (double side : {1.0, -1.0}) {
    const double style = rng.uniform();
    const double setback_max = rng.uniform(1.0, 12.0);
    double u = -extent;
    while (u < extent) {
      const double setback = rng.uniform(0.0, setback_max);
      if (style < 0.5) {  // buildings with gaps (driveways, side streets)
        const double length = rng.uniform(8, 30), depth = rng.uniform(8, 16), height = rng.uniform(5, 20);
        b.add_static_box(u + length / 2, side * (hw + sw + setback + depth / 2), length, depth, -0.3, height,
                         rng.normal(0, 0.03), {rng.uniform(0.1, 0.7), 0.0});
        u += length + (rng.chance(0.4) ? rng.uniform(4, 20) : rng.uniform(0, 1.5));
      } else if (style < 0.65) {  // a wall or fence
        const double length = rng.uniform(10, 40), height = rng.uniform(0.8, 2.6);
        b.add_static_box(u + length / 2, side * (hw + sw + setback + 0.15), length, 0.3, -0.3, height, 0,
                         {rng.uniform(0.1, 0.55), 0.0});
        u += length + rng.uniform(1, 8);
      } else if (style < 0.93) {  // hedges and trees
        b.add_bush(u, side * (hw + sw + setback + 1.0));
        if (rng.chance(0.7)) b.add_tree(u + 1.5, side * (hw + sw + setback + 3.0 + rng.uniform(0, 6)));
        u += rng.uniform(1.5, 4.0);
      } else {  // open ground with the odd tree
        if (rng.chance(0.3)) b.add_tree(u, side * (hw + sw + setback + rng.uniform(2, 15)));
        u += rng.uniform(5, 15);
      }
    }
  }

  // The street's far ends: a row of buildings across it ahead and behind (a T-junction, a bend).
  for (double dir : {1.0, -1.0}) {
    if (!rng.chance(0.6)) continue;
    const double u0 = dir * rng.uniform(45, extent);
    for (double v = -40; v < 40; v += rng.uniform(10, 25)) {
      const double length = rng.uniform(8, 20), height = rng.uniform(4, 14);
      b.add_static_box(u0 + dir * length / 2, v, length, rng.uniform(8, 18), -0.3, height,
                       M_PI / 2 + rng.normal(0, 0.05), {rng.uniform(0.1, 0.6), 0.0});
    }
  }

  // Poles and trees along the kerb.
  for (double side : {1.0, -1.0}) {
    for (double u = -extent + rng.uniform(0, 20); u < extent; u += rng.uniform(12, 40)) {
      b.add_pole(u, side * (hw + rng.uniform(0.3, 0.8)), rng.uniform(0.06, 0.15), rng.uniform(3, 8), {0.45, 0.0});
    }
    if (rng.chance(0.8)) {
      for (double u = -extent + rng.uniform(0, 10); u < extent; u += rng.uniform(7, 16)) {
        b.add_tree(u, side * (hw + sw * rng.uniform(0.4, 0.8)));
      }
    }
  }

  // Parked rows along the kerbs.
  for (double side : {1.0, -1.0}) {
    if (!rng.chance(0.6)) continue;
    const double density = rng.uniform(0.2, 0.55);
    for (double u = -extent + rng.uniform(0, 6); u < extent;) {
      if (rng.chance(density)) {
        const double v = side * (hw - rng.uniform(1.0, 1.3));
        const double yaw = (rng.chance(0.85) ? 0.0 : M_PI) + rng.normal(0, 0.05);
        b.place_vehicle(u, v, yaw);
      }
      u += rng.uniform(5.0, 9.0);
    }
  }

  // Traffic in both lanes.
  const int traffic = rng.integer(0, 3);
  for (int i = 0; i < traffic * 3 && i < 40; ++i) {
    const bool oncoming = rng.chance(0.45);
    const double v = (oncoming ? 1.0 : -1.0) * hw * rng.uniform(0.35, 0.6);
    const double u = rng.uniform(-extent * 0.6, extent);
    b.place_vehicle(u, v, (oncoming ? M_PI : 0.0) + rng.normal(0, 0.04));
  }

  // Pedestrians on the sidewalks, alone or in groups.
  const int groups = rng.integer(0, 5);
  for (int g = 0; g < groups; ++g) {
    const double side = rng.chance(0.5) ? 1.0 : -1.0;
    const double u0 = rng.uniform(-extent * 0.3, extent * 0.8), v0 = side * (hw + rng.uniform(0.5, sw - 0.3));
    const int size = rng.chance(0.6) ? 1 : rng.integer(2, 4);
    for (int k = 0; k < size; ++k) {
      const ObjectShape p = draw_object_shape(rng, "Pedestrian");
      b.place_object(p.type, b.parts_of(p), u0 + k * rng.uniform(0.8, 1.4), v0 + rng.normal(0, 0.3),
                     rng.uniform(-M_PI, M_PI), p.length, p.width, p.height, 0.1, kerb);
    }
  }

  // Cyclists at the road's edge.
  const int cyclists = rng.chance(0.5) ? rng.integer(1, 2) : 0;
  for (int k = 0; k < cyclists; ++k) {
    const ObjectShape c = draw_object_shape(rng, "Cyclist");
    const bool oncoming = rng.chance(0.4);
    const double v = (oncoming ? 1.0 : -1.0) * (hw - rng.uniform(0.6, 1.6));
    b.place_object(c.type, b.parts_of(c), rng.uniform(-extent * 0.3, extent * 0.8), v,
                   (oncoming ? M_PI : 0.0) + rng.normal(0, 0.08), c.length, c.width, c.height, 0.2);
  }
  return scene;
}

}  // namespace voxeld::sim
