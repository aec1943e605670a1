// Hybrid frames: simulated objects ray cast into real scans. Each frame takes a real KITTI scan as its background,
// stands SynthKITTI's vehicles, pedestrians and cyclists on its estimated ground where the scan saw ground and
// holds no above-ground points and no labelled object, scans them with the same HDL-64E model, and merges the two
// along the sensor's rays: a real return whose ray meets an inserted object first is removed, an inserted return
// behind a nearer real one is dropped. Objects from a bank of real objects (object_bank.h) can be pasted as well.
// Labels merge: the real ones (their occlusion raised where inserted objects now hide them) and the inserted ones,
// labelled as SynthKITTI labels its frames under the background's own calibration.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "kitti/dataset.h"
#include "sim/lidar.h"
#include "sim/object_bank.h"

namespace voxeld::sim {

struct HybridOptions {
  int min_objects = 4, max_objects = 10;  // simulated objects tried a frame
  double min_range = 5, max_range = 50;   // metres from the sensor, in the camera's view
  int bank_objects = 0;                   // real objects pasted a frame from the bank
  std::vector<std::string> bank_types = {"Car", "Pedestrian", "Cyclist"};
};

// A real scan and simulated returns of inserted objects merged along the sensor's rays: a real return whose ray meets
// an inserted primitive first (glass and foliage let it through by their pass-through share) is removed; a
// simulated return with a nearer real return in its ray cell is dropped. `object` holds -1 for each real point kept
// and the inserted object's index for each simulated one.
struct MergedScan {
  PointCloud points;  // (N, 4): the real points kept, then the simulated ones kept
  std::vector<int> object;
  int real_removed = 0, simulated_dropped = 0;
};
MergedScan merge_along_rays(const PointCloud& real, const Scene& inserted, const Scan& simulated, Rng& rng);

struct HybridFrame {
  PointCloud points;                // (N, 4)
  std::vector<KittiObject> labels;  // real, then inserted, then pasted
  int inserted = 0, pasted = 0;     // objects that made it into the frame
  int real_removed = 0;             // real returns the inserted objects hid
};

// One hybrid frame on a background (which must have calibration). The same (background, seed) gives the same frame.
HybridFrame make_hybrid_frame(const KittiFrame& background, const HybridOptions& options, const ObjectBank* bank,
                              uint64_t seed, const LidarModel& lidar = {});

struct HybridDatasetOptions {
  std::string backgrounds_root, backgrounds_split;  // split "" or absent file: every frame of the tree
  std::string out_dir;
  int frames = 100;  // frame i lies on background i mod (number of backgrounds)
  uint64_t seed = 0;
  std::string bank_root, bank_split;  // empty: no bank
  HybridOptions frame;
};

// Writes OUT/training/{velodyne,label_2,calib}, OUT/ImageSets/train.txt (every frame) and OUT/backgrounds.txt
// (each frame's background, "ID ROOT:ID"). Throws naming the root, the split or the frame that is missing.
void write_hybrid_dataset(const HybridDatasetOptions& options, const std::function<void(int, int)>& progress = {});

}  // namespace voxeld::sim
