// The job records in SQLite: what is written is read back, survives reopening the file (a server restart), lists
// newest first and by state; a file that is no database is a clear error; a first-schema file is migrated. Then
// SQLite and a real PostgreSQL server under the same tests of ids, claims, leases, cancel requests and replicas.
#include "jobs/job_store.h"

#include <gtest/gtest.h>

#include <sqlite3.h>

#include <filesystem>
#include <set>
#include <thread>

#include "common/error.h"

#include "support/postgres_server.h"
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

namespace voxeld::jobs {
namespace {

// A store written by the first schema (eleven columns, ids from AUTOINCREMENT) opens with its records intact, the
// columns added since at their defaults, and ids going on past every id it gave out.
TEST(JobStore, AFirstSchemaFileIsMigratedWithItsRecordsAndIds) {
  testing::TempDir dir;
  const std::string path = dir.file("jobs.sqlite");
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
    ASSERT_EQ(
        sqlite3_exec(db,
                     "CREATE TABLE jobs (id INTEGER PRIMARY KEY AUTOINCREMENT, kind TEXT NOT NULL, state TEXT NOT "
                     "NULL, request TEXT NOT NULL, created_at REAL NOT NULL, started_at REAL NOT NULL DEFAULT 0, "
                     "finished_at REAL NOT NULL DEFAULT 0, error TEXT NOT NULL DEFAULT '', pid INTEGER NOT NULL "
                     "DEFAULT 0, runs INTEGER NOT NULL DEFAULT 0, resume INTEGER NOT NULL DEFAULT 0);"
                     "INSERT INTO jobs (id, kind, state, request, created_at, runs) VALUES (3, 'train', "
                     "'succeeded', '{}', 1.5, 1), (8, 'eval', 'queued', '{}', 2.5, 0);"
                     "DELETE FROM jobs WHERE id = 8;",
                     nullptr, nullptr, nullptr),
        SQLITE_OK);
    sqlite3_close(db);
  }
  JobStore store(path);
  const JobRecord old = *store.get(3);
  EXPECT_EQ(old.state, JobState::Succeeded);
  EXPECT_EQ(old.runs, 1);
  EXPECT_EQ(old.replica, "");
  EXPECT_EQ(old.lapses, 0);
  EXPECT_EQ(store.insert("eval", "{}", 3), 9);  // 8 was given out once
}

// The engines under the same tests: SQLite, and a real PostgreSQL server started for the test.
class Engines : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    if (GetParam() == "postgresql") {
      if (testing::postgres_bin_dir().empty())
        GTEST_SKIP() << "PostgreSQL is not installed (initdb not found): scripts/install-deps.sh --with-test-tools";
      server_ = std::make_unique<testing::PostgresServer>();
      url_ = server_->create_database("jobs");
    } else {
      url_ = "sqlite:" + dir_.file("jobs.sqlite");
    }
  }
  std::string url_;
  testing::TempDir dir_;
  std::unique_ptr<testing::PostgresServer> server_;
};

TEST_P(Engines, IdsNeverRepeat) {
  JobStore store(url_);
  EXPECT_EQ(store.insert("train", "{}", 1), 1);
  EXPECT_EQ(store.insert("train", "{}", 2, 10), 10);
  store.remove(10);
  EXPECT_EQ(store.insert("train", "{}", 3), 11);
  EXPECT_EQ(store.insert("train", "{}", 4, 5), 12);
  EXPECT_EQ(JobStore(url_).insert("eval", "{}", 5), 13);  // another connection (a replica) goes on from there
}

// Four replicas (a connection each) claiming 200 queued jobs at once: each job claimed exactly once.
TEST_P(Engines, ConcurrentClaimsTakeEveryJobExactlyOnce) {
  constexpr int kJobs = 200, kReplicas = 4;
  {
    JobStore store(url_);
    for (int i = 0; i < kJobs; ++i) store.insert("eval", "{}", i);
  }
  std::vector<std::vector<long>> claimed(kReplicas);
  std::vector<std::thread> threads;
  for (int t = 0; t < kReplicas; ++t) {
    threads.emplace_back([&, t] {
      JobStore store(url_);
      while (auto r = store.claim("r" + std::to_string(t), 100, 200)) {
        EXPECT_EQ(r->state, JobState::Running);
        EXPECT_EQ(r->runs, 1);
        claimed[static_cast<size_t>(t)].push_back(r->id);
      }
    });
  }
  for (auto& th : threads) th.join();
  std::set<long> all;
  size_t total = 0;
  for (const auto& ids : claimed) {
    total += ids.size();
    all.insert(ids.begin(), ids.end());
  }
  EXPECT_EQ(total, static_cast<size_t>(kJobs));
  EXPECT_EQ(all.size(), static_cast<size_t>(kJobs));
  JobStore store(url_);
  EXPECT_EQ(store.count(JobState::Queued), 0);
  EXPECT_EQ(store.count(JobState::Running), kJobs);
  for (int t = 0; t < kReplicas; ++t)
    EXPECT_EQ(store.renew("r" + std::to_string(t), 300).size(), claimed[static_cast<size_t>(t)].size());
}

// A lease that lapses puts the job back in the queue (a train job to resume); the replica that lost it can no
// longer write its record; after max_lapses it fails instead.
TEST_P(Engines, ALapsedLeaseQueuesTheJobAgainAndItsOldReplicaLosesIt) {
  JobStore store(url_);
  const long id = store.insert("train", "{}", 10);
  JobRecord a = *store.claim("a", 11, 20);
  EXPECT_EQ(a.replica, "a");
  EXPECT_DOUBLE_EQ(a.lease_until, 20);
  EXPECT_EQ(store.renew("a", 30).size(), 1u);  // renewed: not lapsed at 25
  EXPECT_TRUE(store.requeue_lapsed(25, 2).empty());
  EXPECT_EQ(store.requeue_lapsed(31, 2), std::vector<long>{id});
  const JobRecord queued = *store.get(id);
  EXPECT_EQ(queued.state, JobState::Queued);
  EXPECT_TRUE(queued.resume);
  EXPECT_EQ(queued.lapses, 1);
  EXPECT_NE(queued.error.find("replica a stopped renewing"), std::string::npos) << queued.error;
  EXPECT_TRUE(store.renew("a", 40).empty());  // a sees it lost the job
  const JobRecord b = *store.claim("b", 32, 40);
  EXPECT_EQ(b.runs, 2);
  a.state = JobState::Succeeded;
  EXPECT_FALSE(store.update(a, "a"));  // a's late outcome is refused
  EXPECT_EQ(store.get(id)->replica, "b");
  EXPECT_EQ(store.requeue_lapsed(41, 2), std::vector<long>{id});
  store.claim("c", 42, 50);
  EXPECT_EQ(store.requeue_lapsed(51, 2), std::vector<long>{id});  // the third lapse: failed
  const JobRecord failed = *store.get(id);
  EXPECT_EQ(failed.state, JobState::Failed);
  EXPECT_NE(failed.error.find("stopped 3 times"), std::string::npos) << failed.error;
}

TEST_P(Engines, ACancelRequestReachesTheReplicaAtItsRenewal) {
  JobStore store(url_);
  const long id = store.insert("eval", "{}", 1);
  store.claim("a", 1, 10);
  store.request_cancel(id);
  const auto held = store.renew("a", 20);
  ASSERT_EQ(held.size(), 1u);
  EXPECT_TRUE(held[0].cancel_requested);
}

TEST_P(Engines, ReplicasAliveAreListedAndSilentOnesDropped) {
  JobStore store(url_);
  store.heartbeat({"a", "127.0.0.1:1", 1, 100, 2});
  store.heartbeat({"b", "127.0.0.1:2", 1, 50, 1});
  store.heartbeat({"a", "127.0.0.1:1", 1, 110, 2});  // renewed
  auto replicas = store.replicas(0);
  ASSERT_EQ(replicas.size(), 2u);
  EXPECT_DOUBLE_EQ(replicas[0].heartbeat_at, 110);
  replicas = store.replicas(60);  // b has been silent since 50
  ASSERT_EQ(replicas.size(), 1u);
  EXPECT_EQ(replicas[0].id, "a");
  store.leave("a");
  EXPECT_TRUE(store.replicas(0).empty());
}

INSTANTIATE_TEST_SUITE_P(JobStore, Engines, ::testing::Values("sqlite", "postgresql"),
                         [](const ::testing::TestParamInfo<std::string>& p) { return p.param; });

}  // namespace
}  // namespace voxeld::jobs
