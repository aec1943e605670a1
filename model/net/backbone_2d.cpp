// backbone_2d: the RPN blocks on the bird's-eye map.
#include "net/stages.h"

namespace voxeld {

namespace net {

Backbone2dImpl::Backbone2dImpl(const DetectorConfig& c, int in) {
  for (size_t b = 0; b < c.rpn_layers.size(); ++b) {
    torch::nn::Sequential block;
    const int f = c.rpn_filters[b];
    for (int l = 0; l < c.rpn_layers[b]; ++l) {
      block->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(l == 0 ? in : f, f, 3)
                                             .stride(l == 0 ? c.rpn_strides[b] : 1)
                                             .padding(1)
                                             .bias(false)));
      block->push_back(torch::nn::BatchNorm2d(torch::nn::BatchNorm2dOptions(f).eps(1e-3).momentum(kBatchNormMomentum)));
      block->push_back(torch::nn::ReLU());
    }
    blocks->push_back(block);
    const int up = c.rpn_upsample_strides[b];
    torch::nn::Sequential deblock;
    deblock->push_back(torch::nn::ConvTranspose2d(
        torch::nn::ConvTranspose2dOptions(f, c.rpn_upsample_filters[b], up).stride(up).bias(false)));
    deblock->push_back(torch::nn::BatchNorm2d(
        torch::nn::BatchNorm2dOptions(c.rpn_upsample_filters[b]).eps(1e-3).momentum(kBatchNormMomentum)));
    deblock->push_back(torch::nn::ReLU());
    deblocks->push_back(deblock);
    out_channels += c.rpn_upsample_filters[b];
    in = f;
  }
  register_module("blocks", blocks);
  register_module("deblocks", deblocks);
}

Backbone2dOutput Backbone2dImpl::forward(const BevMap& bev) {
  std::vector<torch::Tensor> ups;
  torch::Tensor x = bev.map;
  for (size_t b = 0; b < blocks->size(); ++b) {
    x = blocks[b]->as<torch::nn::Sequential>()->forward(x);
    ups.push_back(deblocks[b]->as<torch::nn::Sequential>()->forward(x));
  }
  return {torch::cat(ups, 1)};
}

}  // namespace net

}  // namespace voxeld
