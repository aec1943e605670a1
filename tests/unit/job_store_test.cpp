// The job records in SQLite: what is written is read back, survives reopening the file (a server restart), lists
// newest first and by state; a file that is no database is a clear error.
#include "jobs/job_store.h"

#include <gtest/gtest.h>

#include <filesystem>

#include "common/error.h"

#include "support/test_support.h"

namespace voxeld::jobs {
namespace {

// Ids never repeat: past every id the file gave out and past the caller's floor (the job directories on disk), also
// after the file was truncated to nothing.
TEST(JobStore, IdsNeverRepeat) {
  testing::TempDir dir;
  const std::string path = dir.file("jobs.sqlite");
  {
    JobStore store(path);
    EXPECT_EQ(store.insert("train", "{}", 1), 1);
    EXPECT_EQ(store.insert("train", "{}", 2, 10), 10);
    EXPECT_EQ(store.insert("train", "{}", 3), 11);
    EXPECT_EQ(store.insert("train", "{}", 4, 5), 12);
  }
  std::filesystem::resize_file(path, 0);
  JobStore store(path);
  EXPECT_TRUE(store.list(std::nullopt).empty());
  EXPECT_EQ(store.insert("eval", "{}", 5, 13), 13);
}

TEST(JobStore, RecordsSurviveReopeningTheFile) {
  testing::TempDir dir;
  const std::string path = dir.file("jobs.sqlite");
  long first = 0, second = 0;
  {
    JobStore store(path);
    first = store.insert("train", R"({"kind":"train"})", 100.5);
    second = store.insert("eval", R"({"kind":"eval"})", 101.0);
    EXPECT_LT(first, second);
    JobRecord r = *store.get(first);
    EXPECT_EQ(r.state, JobState::Queued);
    r.state = JobState::Running;
    r.started_at = 102.25;
    r.pid = 4242;
    r.runs = 1;
    r.resume = true;
    r.error = "it's \"quoted\"";
    store.update(r);
  }
  JobStore store(path);
  const JobRecord r = *store.get(first);
  EXPECT_EQ(r.kind, "train");
  EXPECT_EQ(r.request, R"({"kind":"train"})");
  EXPECT_EQ(r.state, JobState::Running);
  EXPECT_DOUBLE_EQ(r.created_at, 100.5);
  EXPECT_DOUBLE_EQ(r.started_at, 102.25);
  EXPECT_EQ(r.pid, 4242);
  EXPECT_EQ(r.runs, 1);
  EXPECT_TRUE(r.resume);
  EXPECT_EQ(r.error, "it's \"quoted\"");
  EXPECT_FALSE(store.get(9999).has_value());
  const auto all = store.list();
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].id, second);  // newest first
  const auto running = store.list(JobState::Running);
  ASSERT_EQ(running.size(), 1u);
  EXPECT_EQ(running[0].id, first);
  EXPECT_TRUE(store.list(JobState::Failed).empty());
}

TEST(JobStore, StatesHaveTheirApiNames) {
  for (JobState s : {JobState::Queued, JobState::Running, JobState::Succeeded, JobState::Failed, JobState::Cancelled,
                     JobState::Interrupted}) {
    EXPECT_EQ(parse_state(state_name(s)), s);
  }
  EXPECT_FALSE(parse_state("done").has_value());
  EXPECT_TRUE(is_terminal(JobState::Cancelled));
  EXPECT_FALSE(is_terminal(JobState::Interrupted));  // it can resume
}

TEST(JobStore, AFileThatIsNoDatabaseIsAClearError) {
  testing::TempDir dir;
  testing::write_text(dir.file("jobs.sqlite"), std::string(4096, 'x'));
  EXPECT_VOXELD_ERROR(JobStore store(dir.file("jobs.sqlite")), "jobs.sqlite", "job");
  EXPECT_VOXELD_ERROR(JobStore store(dir.file("missing/dir/jobs.sqlite")), "cannot open the job database");
}

}  // namespace
}  // namespace voxeld::jobs
