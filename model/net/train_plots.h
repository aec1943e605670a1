// The pictures a training run leaves in its directory, torch-free: losses.png (like the seed's Fig. 5: each loss
// component on the training batches, and the validation total, by epoch) and validation.png (the learning curve).
#pragma once

#include <string>
#include <vector>

#include "net/trainer.h"

namespace voxeld::train {

// One point of the training losses' curve: the mean of the steps since the last point.
struct LossPoint {
  double epoch, total, positive, negative, regression, direction, roi_confidence, roi_regression;
};

void write_loss_plot(const std::string& path, const std::vector<EpochRecord>& epochs,
                     const std::vector<LossPoint>& train_points);

// Each validation's moderate 3D and BEV AP40 against the training samples seen, Car and every other class the model
// detects. Nothing is written before the first validation.
void write_validation_plot(const std::string& path, const std::vector<EpochRecord>& epochs);

}  // namespace voxeld::train
