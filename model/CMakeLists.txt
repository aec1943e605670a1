# The voxeld library: geometry, KITTI I/O, point clouds, rendering (and later the networks). No HTTP, no JSON.
add_library(voxeld_model STATIC
  common/assignment.cpp
  common/error.cpp
  common/text.cpp
  detector/config.cpp
  detector/results.cpp
  detector/roi_point_features.cpp
  detector/roi_targets.cpp
  detector/sample.cpp
  detector/surround.cpp
  detector/box_fusion.cpp
  detector/targets.cpp
  detector/voxelizer.cpp
  eval/eval_plots.cpp
  eval/eval_report.cpp
  eval/kitti_eval.cpp
  eval/tracking_eval.cpp
  geometry/box3d.cpp
  geometry/iou.cpp
  geometry/registration_pcl.cpp
  io/image_header.cpp
  io/point_cloud.cpp
  io/point_cloud_pcl.cpp
  io/torch_pickle.cpp
  io/zip_archive.cpp
  kitti/calib.cpp
  kitti/camera_geometry.cpp
  kitti/dataset.cpp
  kitti/image_set.cpp
  kitti/label.cpp
  kitti/tracking_label.cpp
  net/distributed.cpp
  render/plots.cpp
  render/render.cpp
  sim/ground_pcl.cpp
  sim/hybrid.cpp
  sim/lidar.cpp
  sim/object_bank.cpp
  sim/raycast.cpp
  sim/realism.cpp
  sim/scene.cpp
  sim/synth_image.cpp
  sim/synth_kitti.cpp
  track/tracker.cpp
)
target_include_directories(voxeld_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(voxeld_model
  PUBLIC Eigen3::Eigen Threads::Threads OpenMP::OpenMP_CXX
  PRIVATE voxeld_warnings ${OpenCV_LIBS} PkgConfig::PCL_IO PkgConfig::PCL_SAC PkgConfig::PCL_REGISTRATION ZLIB::ZLIB)
target_include_directories(voxeld_model SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})

# The networks: the only translation units that include LibTorch (its headers cost ~25 s a file to compile).
add_library(voxeld_net STATIC
  net/backbone_2d.cpp
  net/backbone_3d.cpp
  net/checkpoint.cpp
  net/data_parallel.cpp
  net/dense_head.cpp
  net/detector.cpp
  net/losses.cpp
  net/vfe.cpp
  net/inference.cpp
  net/trainer.cpp
  net/train_data.cpp
  net/train_plots.cpp
  net/sparse_ops.cpp
  net/train_kernels.cpp
  net/roi_head.cpp
  net/surround.cpp
)
target_include_directories(voxeld_net PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_include_directories(voxeld_net SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
target_link_libraries(voxeld_net PUBLIC voxeld_model PRIVATE voxeld_warnings ${TORCH_LIBRARIES})
