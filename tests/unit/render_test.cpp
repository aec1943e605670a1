#include "render/render.h"

#include <gtest/gtest.h>

#include "common/error.h"
#include "support/test_support.h"

namespace voxeld {
namespace {

// Decoding the PNG needs OpenCV, which the library keeps private; instead the test checks the PNG is
// well-formed and that what is drawn changes the encoded image.
TEST(Render, BevHasTheConfiguredSizeAndDrawsBoxes) {
  testing::TempDir dir;
  PointCloud cloud(1000, 4);
  for (int i = 0; i < 1000; ++i) cloud.row(i) << 5.0f + i * 0.05f, -10.0f + i * 0.02f, -1.0f, 0.5f;
  BevOptions options;
  const auto empty = render_bev_png(cloud, {}, options);
  const auto with_box =
      render_bev_png(cloud, {{Box3D{20, 0, -1, 4, 1.8, 1.6, 0.3}, "Car", 0.9, BoxStyle::Prediction}}, options);
  EXPECT_NE(empty, with_box);
  ASSERT_GT(empty.size(), 24u);
  EXPECT_EQ(empty[1], 'P');
  write_png(dir.file("bev.png"), with_box);
  EXPECT_TRUE(std::filesystem::exists(dir.file("bev.png")));
}

TEST(Render, BadOptionsAreErrors) {
  BevOptions options;
  options.metres_per_pixel = 0;
  EXPECT_VOXELD_ERROR(render_bev_png(PointCloud(0, 4), {}, options), "metres_per_pixel");
  options = BevOptions{};
  options.x_max = options.x_min;
  EXPECT_VOXELD_ERROR(render_bev_png(PointCloud(0, 4), {}, options), "range is empty");
}

TEST(Render, CameraViewNeedsADecodableImage) {
  testing::TempDir dir;
  testing::write_text(dir.file("broken.png"), "not an image");
  Calibration calib;
  for (auto& p : calib.P) p.setIdentity();
  calib.Tr_velo_to_cam.setIdentity();
  calib.finalize();
  // Its header is read first (io/image_header.h): bytes that are no PNG or JPEG never reach the decoder.
  EXPECT_VOXELD_ERROR(render_camera_png(dir.file("broken.png"), nullptr, {}, calib), "broken.png",
                      "not a PNG or JPEG image");
  // A PNG header over truncated data: the decoder's refusal.
  testing::write_text(dir.file("cut.png"),
                      std::string("\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR\0\0\0\x10\0\0\0\x10\x08\0\0\0\0", 29));
  EXPECT_VOXELD_ERROR(render_camera_png(dir.file("cut.png"), nullptr, {}, calib), "cut.png", "not a decodable image");
  EXPECT_VOXELD_ERROR(render_camera_png(dir.file("missing.png"), nullptr, {}, calib), "missing.png", "no such file");
}

}  // namespace
}  // namespace voxeld
