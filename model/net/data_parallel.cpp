// LibTorch's c10d (TCPStore, ProcessGroupGloo) behind net/data_parallel.h. One of the translation units with
// LibTorch, and the only one with c10d and Gloo.
#include "net/data_parallel.h"

#include <torch/csrc/distributed/c10d/PrefixStore.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <cstdlib>

#include "common/error.h"

namespace voxeld::net {

using Clock = std::chrono::steady_clock;

struct DataParallel::Impl {
  DistributedOptions options;
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
  Stats stats;

  // A collective's failure (a peer gone, a timeout) as voxeld's error, naming the rank and the rendezvous.
  [[noreturn]] void fail(const std::string& what, const std::exception& e) const {
    std::string message = e.what();
    if (const auto* c10 = dynamic_cast<const c10::Error*>(&e)) message = c10->what_without_backtrace();
    if (message.size() > 400) message = message.substr(0, 400) + "...";
    throw io_error("data-parallel training, rank " + std::to_string(options.rank) + " of " +
                   std::to_string(options.world_size) + " (master " + options.master_addr + ":" +
                   std::to_string(options.master_port) + "): " + what + " failed: " + message +
                   " (a rank stopped, or waited past --dist-timeout " + std::to_string(options.timeout_seconds) +
                   " s)");
  }

  // A collective started (start() returns its Work), its failure to start or to finish as fail().
  template <class Start>
  c10::intrusive_ptr<c10d::Work> begin(const std::string& what, Start&& start) {
    try {
      return start();
    } catch (const std::exception& e) {
      fail(what, e);
    }
  }
  void wait(const c10::intrusive_ptr<c10d::Work>& work, const std::string& what) {
    try {
      work->wait();
    } catch (const std::exception& e) {
      fail(what, e);
    }
  }
};

DataParallel::DataParallel(const DistributedOptions& options) : impl_(std::make_unique<Impl>()) {
  validate(options);
  impl_->options = options;
  const auto timeout = std::chrono::milliseconds(static_cast<int64_t>(options.timeout_seconds * 1000.0 + 0.5));
  try {
    c10d::TCPStoreOptions store_options;
    store_options.port = static_cast<std::uint16_t>(options.master_port);
    store_options.isServer = options.rank == 0;
    store_options.numWorkers = static_cast<std::size_t>(options.world_size);
    store_options.waitWorkers = true;  // every rank's constructor returns once all have connected
    store_options.timeout = timeout;
    auto tcp = c10::make_intrusive<c10d::TCPStore>(options.master_addr, store_options);
    impl_->store = c10::make_intrusive<c10d::PrefixStore>("voxeld", tcp);
  } catch (const std::exception& e) {
    impl_->fail("the rendezvous (all " + std::to_string(options.world_size) + " ranks connecting to the store)", e);
  }
  try {
    auto group_options = c10d::ProcessGroupGloo::Options::create(timeout);
    // GLOO_SOCKET_IFNAME names the interface peers reach this rank on (as in torch.distributed); on one machine,
    // loopback; otherwise the address this host's name resolves to.
    const char* interface = std::getenv("GLOO_SOCKET_IFNAME");
    const bool loopback =
        options.master_addr == "127.0.0.1" || options.master_addr == "localhost" || options.master_addr == "::1";
    if (interface != nullptr && *interface != '\0')
      group_options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(interface));
    else if (loopback)
      group_options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
    else
      group_options->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    group_options->threads = 2;
    impl_->group =
        c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, options.rank, options.world_size, group_options);
  } catch (const std::exception& e) {
    impl_->fail("connecting the Gloo process group", e);
  }
}

DataParallel::~DataParallel() = default;

int DataParallel::rank() const {
  return impl_->options.rank;
}
int DataParallel::world_size() const {
  return impl_->options.world_size;
}
const DataParallel::Stats& DataParallel::stats() const {
  return impl_->stats;
}
void DataParallel::reset_stats() {
  impl_->stats = Stats{};
}

void DataParallel::broadcast(const std::vector<torch::Tensor>& tensors) {
  const auto start = Clock::now();
  torch::NoGradGuard no_grad;
  for (const torch::Tensor& t : tensors) {
    // One tensor a call: a broadcast needs a contiguous buffer; copied back where it was not.
    std::vector<torch::Tensor> one = {t.is_contiguous() ? t : t.contiguous()};
    impl_->wait(impl_->begin("broadcast", [&] { return impl_->group->broadcast(one); }), "broadcast");
    if (!one[0].is_same(t)) t.copy_(one[0]);
  }
  impl_->stats.seconds += std::chrono::duration<double>(Clock::now() - start).count();
}

std::vector<double> DataParallel::sum(const std::vector<double>& values) {
  if (values.empty()) return {};
  const auto start = Clock::now();
  std::vector<torch::Tensor> one = {torch::tensor(values, torch::kFloat64)};
  const std::string what = "all-reduce of " + std::to_string(values.size()) + " numbers";
  impl_->wait(impl_->begin(what, [&] { return impl_->group->allreduce(one); }), what);
  const double* p = one[0].data_ptr<double>();
  impl_->stats.seconds += std::chrono::duration<double>(Clock::now() - start).count();
  return std::vector<double>(p, p + values.size());
}

std::vector<double> DataParallel::sum_gradients(const std::vector<torch::Tensor>& parameters,
                                                const std::vector<double>& also) {
  // Which gradients exist anywhere (the same bucket layout on every rank, whatever this rank's batch reached),
  // with the caller's numbers in the same small all-reduce.
  std::vector<double> defined = also;
  for (const torch::Tensor& p : parameters) defined.push_back(p.grad().defined() ? 1.0 : 0.0);
  defined = sum(defined);
  const std::vector<double> also_summed(defined.begin(), defined.begin() + static_cast<std::ptrdiff_t>(also.size()));
  defined.erase(defined.begin(), defined.begin() + static_cast<std::ptrdiff_t>(also.size()));
  const auto start = Clock::now();
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> grads;
  for (size_t i = 0; i < parameters.size(); ++i) {
    if (defined[i] == 0) continue;
    torch::Tensor p = parameters[i];
    if (!p.grad().defined()) p.mutable_grad() = torch::zeros_like(p);
    grads.push_back(p.grad());
  }
  // Buckets of about kBucketBytes, each flattened into one buffer and all-reduced; all in flight before the first
  // wait (Gloo runs them in order on its threads).
  std::vector<std::vector<torch::Tensor>> buckets;
  int64_t bytes = 0, bucket_bytes = 0;
  for (const torch::Tensor& g : grads) {
    const int64_t b = g.numel() * static_cast<int64_t>(g.element_size());
    if (buckets.empty() || bucket_bytes + b > kBucketBytes) buckets.emplace_back(), bucket_bytes = 0;
    buckets.back().push_back(g);
    bucket_bytes += b, bytes += b;
  }
  std::vector<std::vector<torch::Tensor>> flat(buckets.size());
  std::vector<c10::intrusive_ptr<c10d::Work>> works;
  for (size_t k = 0; k < buckets.size(); ++k) {
    std::vector<torch::Tensor> pieces;
    for (const torch::Tensor& g : buckets[k]) pieces.push_back(g.reshape({-1}));
    flat[k] = {torch::cat(pieces)};
    works.push_back(impl_->begin("gradient all-reduce", [&] { return impl_->group->allreduce(flat[k]); }));
  }
  for (size_t k = 0; k < buckets.size(); ++k) {
    impl_->wait(works[k], "gradient all-reduce");
    int64_t offset = 0;
    for (torch::Tensor& g : buckets[k]) {
      g.copy_(flat[k][0].narrow(0, offset, g.numel()).view_as(g));
      offset += g.numel();
    }
  }
  impl_->stats.seconds += std::chrono::duration<double>(Clock::now() - start).count();
  impl_->stats.gradient_bytes_step = bytes;
  impl_->stats.buckets_step = static_cast<int>(buckets.size());
  return also_summed;
}

}  // namespace voxeld::net
