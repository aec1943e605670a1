// Data-parallel training through the real voxeld binary: ranks as processes on loopback (c10d TCPStore + Gloo).
//   - 2 ranks at batch 1 train the weights 1 process at batch 2 trains (BatchNorm frozen, RoI dropout off: then
//     nothing in a step depends on how the global batch is split), also across a cancel and --resume;
//   - a killed rank makes the survivor exit non-zero within --dist-timeout; a rank that never arrives is an error
//     within it; bad --world-size / --rank / --master values are clear errors.
// The checkpoints are compared in this process (LibTorch), the runs are the CLI's.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <thread>

#include "common/text.h"
#include "net/detector.h"
#include "net/stages.h"
#include "support/test_support.h"

extern char** environ;

namespace voxeld {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

using testing::RunResult;

RunResult run_voxeld(const std::string& args, const std::string& env = "") {
  return testing::run_command(VOXELD_BINARY, args, env);
}

// A voxeld process in the background, its output to a file.
struct Background {
  pid_t pid = -1;
  std::string log;
  Background(const std::vector<std::string>& args, const std::string& log_file) : log(log_file) {
    std::vector<std::string> all = {VOXELD_BINARY};
    all.insert(all.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 1, log_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    if (posix_spawn(&pid, argv[0], &actions, nullptr, argv.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
  }
  // The exit status, or -1 when it is still running after `seconds`.
  int wait_for(double seconds) {
    const auto end = Clock::now() + std::chrono::duration<double>(seconds);
    while (Clock::now() < end) {
      int status = 0;
      if (waitpid(pid, &status, WNOHANG) == pid) {
        pid = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return -1;
  }
  std::string output() const {
    std::ifstream in(log);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  }
  ~Background() {
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
  }
};

// A loopback port free now (the kernel's pick), for a rank 0 started by hand.
std::string free_port() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(addr);
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &length);
  close(fd);
  return std::to_string(ntohs(addr.sin_port));
}

bool wait_until(const std::function<bool()>& pred, double seconds) {
  const auto end = Clock::now() + std::chrono::duration<double>(seconds);
  while (Clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

// The largest difference between two checkpoints' parameters, and the largest change from `initial`.
struct WeightGap {
  double between = 0, moved = 0;
};
WeightGap compare(const std::string& a, const std::string& b, const std::string& initial) {
  const auto da = Detector::load(a), db = Detector::load(b), d0 = Detector::load(initial);
  const auto pa = da->impl().network->named_parameters(), pb = db->impl().network->named_parameters();
  const auto p0 = d0->impl().network->named_parameters();
  WeightGap gap;
  for (const auto& item : pa) {
    const torch::Tensor& other = pb[item.key()];
    gap.between = std::max(gap.between, (item.value() - other).abs().max().item<double>());
    gap.moved = std::max(gap.moved, (item.value() - p0[item.key()]).abs().max().item<double>());
  }
  return gap;
}

// The frame counts and settings every run below shares: 4 SynthKITTI frames, the two-stage CPU config with
// nothing that depends on the batch's split (BatchNorm frozen, RoI dropout off), one thread a process.
const std::string kExact =
    " --config cpu_default_roi --set freeze_batch_norm=true --set roi_dropout=0 --set optimizer=sgd"
    " --seed 3"
    " --threads 1 --checkpoint-minutes 60";

class Distributed : public ::testing::Test {
 protected:
  void SetUp() override {
    data_ = dir_.file("synth");
    ASSERT_EQ(run_voxeld("simulate --out " + data_ + " --frames 4 --seed 3 --no-images").exit_code, 0);
  }
  testing::TempDir dir_;
  std::string data_;
};

// The first train line of losses.csv (step 1 alone): its total loss.
double first_train_loss(const std::string& csv_path) {
  for (const auto& line : text::split_lines(text::read_file(csv_path))) {
    const std::string l(line);
    const auto at = l.find(",train,");
    if (at != std::string::npos) return std::stod(l.substr(at + 7));
  }
  return -1;
}

TEST_F(Distributed, TwoRanksAtBatchOneTrainAsOneProcessAtBatchTwo) {
  const std::string common = " --data " + data_ + ":all" + kExact + " --epochs 3";
  const RunResult one = run_voxeld("train" + common + " --batch-size 2 --out " + dir_.file("one"));
  ASSERT_EQ(one.exit_code, 0) << one.output;
  const RunResult two = run_voxeld("train" + common + " --batch-size 1 --local-ranks 2 --out " + dir_.file("two"));
  ASSERT_EQ(two.exit_code, 0) << two.output;
  EXPECT_NE(two.output.find("on 2 ranks"), std::string::npos) << two.output;
  EXPECT_NE(two.output.find("gradient bytes all-reduced a step"), std::string::npos) << two.output;
  EXPECT_NE(two.output.find("rank 1: 6 steps"), std::string::npos) << two.output;  // 4 frames, 2 a step, 3 epochs

  const WeightGap gap =
      compare(dir_.file("one/latest.ckpt"), dir_.file("two/latest.ckpt"), dir_.file("one/epoch_1.ckpt"));
  std::printf("weights after 6 steps: largest difference %.3g, largest change since epoch 1 %.3g\n", gap.between,
              gap.moved);
  EXPECT_GT(gap.moved, 1e-4) << "training did not move the weights: the comparison would prove nothing";
  EXPECT_LT(gap.between, 1e-5) << "2 ranks x batch 1 differ from 1 process x batch 2";
  // The logged loss is the global batch's.
  const double loss_one = first_train_loss(dir_.file("one/losses.csv"));
  EXPECT_GT(loss_one, 0);
  EXPECT_NEAR(first_train_loss(dir_.file("two/losses.csv")), loss_one, 1e-5 * loss_one);
  // Only rank 0 wrote: one losses.csv, checkpoints, no second set.
  EXPECT_TRUE(fs::exists(dir_.file("two/epoch_3.ckpt")));

  // Two ranks cancelled part-way (SIGTERM to the launcher, passed on to both) and resumed: the same weights.
  {
    Background three({"train",
                      "--data",
                      data_ + ":all",
                      "--config",
                      "cpu_default_roi",
                      "--set",
                      "freeze_batch_norm=true",
                      "--set",
                      "roi_dropout=0",
                      "--set",
                      "optimizer=sgd",
                      "--seed",
                      "3",
                      "--threads",
                      "1",
                      "--checkpoint-minutes",
                      "60",
                      "--epochs",
                      "3",
                      "--batch-size",
                      "1",
                      "--local-ranks",
                      "2",
                      "--out",
                      dir_.file("three"),
                      "--progress-file",
                      dir_.file("progress.json")},
                     dir_.file("three.log"));
    ASSERT_GT(three.pid, 0);
    // Progress is written from the first step on: stopped after it (and, at 6 steps, most likely before the end).
    ASSERT_TRUE(wait_until([&] { return fs::exists(dir_.file("progress.json")); }, 120)) << three.output();
    kill(three.pid, SIGTERM);
    const int status = three.wait_for(120);
    const std::string out = three.output();
    ASSERT_TRUE(status == 3 || status == 0) << status << "\n" << out;  // 3: stopped on request, checkpointed
    if (status == 3) {
      EXPECT_NE(out.find("cancelled after"), std::string::npos) << out;
    }
  }
  const RunResult resumed =
      run_voxeld("train" + common + " --batch-size 1 --local-ranks 2 --resume --out " + dir_.file("three"));
  ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
  EXPECT_LT(
      compare(dir_.file("one/latest.ckpt"), dir_.file("three/latest.ckpt"), dir_.file("one/epoch_1.ckpt")).between,
      1e-5)
      << "a cancelled and resumed 2-rank run differs";

  // --resume needs the world size the run was trained on.
  const RunResult wrong =
      run_voxeld("train" + common + " --batch-size 1 --local-ranks 3 --resume --out " + dir_.file("two"));
  EXPECT_NE(wrong.exit_code, 0);
  EXPECT_NE(wrong.output.find("was trained on 2 rank(s); resume it with --world-size 2"), std::string::npos)
      << wrong.output;
}

TEST_F(Distributed, AKilledRankMakesTheSurvivorFailWithinTheTimeout) {
  const std::string port = free_port();
  auto rank = [&](int r) {
    return std::vector<std::string>{"train",
                                    "--data",
                                    data_ + ":all",
                                    "--config",
                                    "cpu_default_roi",
                                    "--epochs",
                                    "200",
                                    "--threads",
                                    "1",
                                    "--out",
                                    dir_.file("run"),
                                    "--world-size",
                                    "2",
                                    "--rank",
                                    std::to_string(r),
                                    "--master",
                                    "127.0.0.1:" + port,
                                    "--dist-timeout",
                                    "20",
                                    "--progress-file",
                                    dir_.file("p" + std::to_string(r) + ".json")};
  };
  Background r0(rank(0), dir_.file("r0.log")), r1(rank(1), dir_.file("r1.log"));
  ASSERT_TRUE(wait_until([&] { return fs::exists(dir_.file("p0.json")); }, 120)) << r0.output() << r1.output();
  EXPECT_FALSE(fs::exists(dir_.file("p1.json"))) << "only rank 0 reports progress";
  kill(r1.pid, SIGKILL);
  const auto killed = Clock::now();
  const int status = r0.wait_for(40);
  const double seconds = std::chrono::duration<double>(Clock::now() - killed).count();
  ASSERT_NE(status, -1) << "rank 0 still runs " << seconds << " s after its peer was killed";
  std::printf("rank 0 exited %.2f s after rank 1 was killed, status %d\n", seconds, status);
  EXPECT_NE(status, 0) << r0.output();
  EXPECT_LT(seconds, 20 + 5);
  EXPECT_NE(r0.output().find("data-parallel training, rank 0 of 2"), std::string::npos) << r0.output();
}

TEST_F(Distributed, ARankThatNeverArrivesIsAnErrorWithinTheTimeout) {
  const auto start = Clock::now();
  const std::string port = free_port();
  RunResult r = run_voxeld("train --data " + data_ + ":all --out " + dir_.file("run") +
                           " --world-size 2 --rank 0 --master 127.0.0.1:" + port + " --dist-timeout 3");
  const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_LT(seconds, 3 + 10) << r.output;
  EXPECT_NE(r.output.find("rendezvous"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("127.0.0.1:" + port), std::string::npos) << r.output;
}

TEST_F(Distributed, BadDistributedArgumentsAreClearErrors) {
  const std::string base = "train --data " + data_ + ":all --out " + dir_.file("run");
  struct Case {
    std::string args, message;
  };
  for (const Case& c : std::vector<Case>{
           {" --world-size 0 --rank 0", "--world-size 0: must be in [1, 4096]"},
           {" --world-size 2 --rank 2 --master 127.0.0.1:29999", "--rank 2: must be in [0, 1] for --world-size 2"},
           {" --world-size 2 --master 127.0.0.1:29999", "--world-size 2 needs --rank R"},
           {" --world-size 2 --rank 1 --master nohost", "--master 'nohost': expected HOST:PORT"},
           {" --world-size 2 --rank 1 --master host:99999", "--master port 99999: must be in [1, 65535]"},
           {" --world-size 2 --rank 1 --master host:http", "'http' is not an integer"},
           {" --local-ranks 2 --rank 0", "--local-ranks starts its own ranks"},
           {" --world-size 2 --rank 0 --dist-timeout 0", "--dist-timeout: must be positive"},
       }) {
    const RunResult r = run_voxeld(base + c.args);
    EXPECT_EQ(r.exit_code, 2) << c.args << "\n" << r.output;
    EXPECT_NE(r.output.find(c.message), std::string::npos) << c.args << "\n" << r.output;
  }
  // torchrun's variables, named where they are wrong.
  for (const Case& c : std::vector<Case>{{"WORLD_SIZE=two", "$WORLD_SIZE: 'two' is not an integer"},
                                         {"WORLD_SIZE=2 RANK=5", "--rank 5: must be in [0, 1]"},
                                         {"MASTER_PORT=0 WORLD_SIZE=2 RANK=0", "--master port 0"}}) {
    const RunResult r = run_voxeld(base, c.args);
    EXPECT_EQ(r.exit_code, 2) << c.args << "\n" << r.output;
    EXPECT_NE(r.output.find(c.message), std::string::npos) << c.args << "\n" << r.output;
  }
}

}  // namespace
}  // namespace voxeld
