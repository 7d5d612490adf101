#include "server/index.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <set>

#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace hitpr::server {
namespace {

std::vector<float> RandomUnit(int n, int d, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> g;
  std::vector<float> v(static_cast<std::size_t>(n) * d);
  for (int i = 0; i < n; ++i) {
    double norm = 0;
    for (int j = 0; j < d; ++j) norm += std::pow(v[i * d + j] = g(rng), 2);
    for (int j = 0; j < d; ++j) v[i * d + j] /= static_cast<float>(std::sqrt(norm));
  }
  return v;
}

// Exact top-k by brute force: an independent computation to compare against.
std::vector<uint64_t> BruteForce(const std::vector<float>& base, int n, int d, const float* q,
                                 int k, const std::set<uint64_t>& allowed) {
  std::vector<std::pair<float, uint64_t>> s;
  for (int i = 0; i < n; ++i) {
    if (!allowed.count(i + 1)) continue;
    float ip = 0;
    for (int j = 0; j < d; ++j) ip += base[i * d + j] * q[j];
    s.push_back({-ip, static_cast<uint64_t>(i + 1)});
  }
  std::sort(s.begin(), s.end());
  std::vector<uint64_t> out;
  for (int i = 0; i < k && i < static_cast<int>(s.size()); ++i) out.push_back(s[i].second);
  return out;
}

struct Fixture {
  int n = 2000, d = 32;
  std::vector<float> base = RandomUnit(n, d, 1);
  std::vector<uint64_t> ids;
  std::vector<IndexedMeta> meta;
  Fixture() {
    for (int i = 0; i < n; ++i) {
      ids.push_back(i + 1);
      meta.push_back({i % 2 ? "odd" : "even", static_cast<double>(i)});
    }
  }
};

// Stored vector `row` plus `scale` times `noise` (f.d values), normalised: a query near it.
std::vector<float> NoisyQuery(const Fixture& f, int row, float scale, const float* noise) {
  std::vector<float> query(f.d);
  double norm = 0;
  for (int j = 0; j < f.d; ++j)
    norm += std::pow(query[j] = f.base[row * f.d + j] + scale * noise[j], 2);
  for (float& v : query) v /= static_cast<float>(std::sqrt(norm));
  return query;
}

TEST(IndexTest, FlatMatchesBruteForceWithFiltersAndDeletes) {
  Fixture f;
  MapSettings flat;
  flat.index_type = IndexType::kFlat;
  auto index = MapIndex::Create(f.d, flat);
  ASSERT_TRUE(index.ok());
  ASSERT_TRUE((*index)->Add(f.ids, f.base.data(), f.meta).ok());
  auto queries = RandomUnit(20, f.d, 2);
  std::set<uint64_t> all(f.ids.begin(), f.ids.end());
  for (int q = 0; q < 20; ++q) {
    auto hits = (*index)->Search(&queries[q * f.d], 10, {});
    std::vector<uint64_t> got;
    for (auto& h : *hits) got.push_back(h.first);
    EXPECT_EQ(got, BruteForce(f.base, f.n, f.d, &queries[q * f.d], 10, all));
  }
  // Filter: odd session, timestamps in [100, 1500].
  QueryFilter filter;
  filter.include_sessions = {"odd"};
  filter.min_timestamp = 100;
  filter.max_timestamp = 1500;
  std::set<uint64_t> allowed;
  for (int i = 100; i <= 1500; ++i)
    if (i % 2) allowed.insert(i + 1);
  auto hits = (*index)->Search(queries.data(), 25, filter);
  std::vector<uint64_t> got;
  for (auto& h : *hits) got.push_back(h.first);
  EXPECT_EQ(got, BruteForce(f.base, f.n, f.d, queries.data(), 25, allowed));
  // Exclusion leaving fewer than k places: all of them come back.
  QueryFilter narrow;
  narrow.min_timestamp = 1995;
  EXPECT_EQ((*index)->Search(queries.data(), 10, narrow)->size(), 5u);
  // Deletes really remove results.
  std::vector<uint64_t> top(got.begin(), got.begin() + 5);
  EXPECT_EQ((*index)->Remove(top), 5u);
  for (uint64_t id : top) allowed.erase(id);
  hits = (*index)->Search(queries.data(), 25, filter);
  got.clear();
  for (auto& h : *hits) got.push_back(h.first);
  EXPECT_EQ(got, BruteForce(f.base, f.n, f.d, queries.data(), 25, allowed));
  EXPECT_EQ((*index)->size(), 1995u);
}

// An IVF training kept across a restart: a fresh index given it answers every query exactly
// as the trained one did (same centroids, same codes), keeps its training time and size, and
// refuses trainings of another shape.
TEST(IndexTest, AKeptIvfTrainingGivesTheSameSearchWithoutTrainingAgain) {
  Fixture f;
  for (int pca : {0, 16}) {
    MapSettings s;
    s.index_type = IndexType::kIvf;
    s.ivf_nprobe = 4;  // few lists probed: another training would answer differently
    s.pca_dim = pca;
    auto trained = MapIndex::Create(f.d, s);
    ASSERT_TRUE(trained.ok());
    EXPECT_EQ((*trained)->TrainingBytes(), "");  // nothing trained yet
    ASSERT_TRUE((*trained)->Add(f.ids, f.base.data(), f.meta).ok());
    const std::string bytes = (*trained)->TrainingBytes();
    ASSERT_FALSE(bytes.empty());
    absl::SleepFor(absl::Milliseconds(20));
    auto restarted = MapIndex::Create(f.d, s);
    ASSERT_TRUE((*restarted)->UseTraining(bytes).ok());
    ASSERT_TRUE((*restarted)->Add(f.ids, f.base.data(), f.meta).ok());
    EXPECT_EQ((*restarted)->trained_at(), (*trained)->trained_at());  // not trained again
    auto fresh = MapIndex::Create(f.d, s);  // what training again gives, for contrast
    ASSERT_TRUE((*fresh)->Add(f.ids, f.base.data(), f.meta).ok());
    EXPECT_NE((*fresh)->trained_at(), (*trained)->trained_at());
    auto noise = RandomUnit(100, f.d, 9);
    for (int q = 0; q < 100; ++q) {
      const std::vector<float> query = NoisyQuery(f, q * 19, 0.5f, &noise[q * f.d]);
      auto a = (*trained)->Search(query.data(), 10, {});
      auto b = (*restarted)->Search(query.data(), 10, {});
      ASSERT_TRUE(a.ok() && b.ok());
      ASSERT_EQ(*a, *b) << "query " << q << " pca " << pca;
    }
    // Another size, another PCA, another type, damaged bytes: refused, nothing kept.
    auto wide = MapIndex::Create(f.d * 2, s);
    EXPECT_EQ((*wide)->UseTraining(bytes).code(), absl::StatusCode::kInvalidArgument);
    MapSettings other = s;
    other.pca_dim = pca ? 0 : 8;
    EXPECT_FALSE((*MapIndex::Create(f.d, other))->UseTraining(bytes).ok());
    MapSettings flat;
    flat.index_type = IndexType::kFlat;
    EXPECT_FALSE((*MapIndex::Create(f.d, flat))->UseTraining(bytes).ok());
    std::string damaged = bytes.substr(0, bytes.size() / 2);
    EXPECT_FALSE((*MapIndex::Create(f.d, s))->UseTraining(damaged).ok());
  }
}

// The exact copy in a file (IndexStorage): past the threshold an IVF map answers exactly as
// the same map with its copy in memory (same ids, same scores), filtered and unfiltered, after
// deletes too; its file holds a row per place, memory no longer holds the floats, and the
// file goes with the index.
TEST(IndexTest, AnExactCopyInItsFileAnswersAsInMemory) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nprobe = 4;
  const std::string path = ::testing::TempDir() + "/exact-" + std::to_string(getpid()) + ".vectors";
  IndexStorage storage{path, 1500};
  auto memory = MapIndex::Create(f.d, s);
  auto filed = MapIndex::Create(f.d, s, storage);
  ASSERT_TRUE(memory.ok() && filed.ok());
  // In two halves: the move to the file happens between them.
  const std::size_t half = f.ids.size() / 2;
  for (auto* index : {memory->get(), filed->get()}) {
    std::vector<uint64_t> a(f.ids.begin(), f.ids.begin() + half),
        b(f.ids.begin() + half, f.ids.end());
    std::vector<IndexedMeta> ma(f.meta.begin(), f.meta.begin() + half),
        mb(f.meta.begin() + half, f.meta.end());
    ASSERT_TRUE(index->Add(a, f.base.data(), ma).ok());
    EXPECT_FALSE(index->exact_in_file());
    ASSERT_TRUE(index->Add(b, f.base.data() + half * f.d, mb).ok());
  }
  EXPECT_FALSE((*memory)->exact_in_file());
  EXPECT_TRUE((*filed)->exact_in_file());
  ASSERT_TRUE(std::filesystem::exists(path));
  EXPECT_EQ(std::filesystem::file_size(path), f.ids.size() * f.d * sizeof(float));
  EXPECT_EQ((*memory)->memory_bytes() - (*filed)->memory_bytes(),
            f.ids.size() * f.d * sizeof(float));
  QueryFilter odd;
  odd.include_sessions = {"odd"};
  QueryFilter late;  // leaves fewer than k places: the exact scan of the file fills them
  late.min_timestamp = 1995;
  auto compare = [&](const char* when) {
    auto queries = RandomUnit(30, f.d, 7);
    for (int q = 0; q < 30; ++q) {
      for (const QueryFilter& filter : {QueryFilter{}, odd, late}) {
        auto a = (*memory)->Search(&queries[q * f.d], 10, filter);
        auto b = (*filed)->Search(&queries[q * f.d], 10, filter);
        ASSERT_TRUE(a.ok() && b.ok()) << when;
        ASSERT_EQ(*a, *b) << when << " query " << q;
      }
    }
    EXPECT_EQ((*memory)->Ids(), (*filed)->Ids()) << when;
  };
  compare("filled");
  // Deletes move the last rows into the holes; the answers stay the same.
  std::vector<uint64_t> gone;
  for (uint64_t id = 3; id <= 2000; id += 7) gone.push_back(id);
  EXPECT_EQ((*memory)->Remove(gone), gone.size());
  EXPECT_EQ((*filed)->Remove(gone), gone.size());
  EXPECT_EQ(std::filesystem::file_size(path), (f.ids.size() - gone.size()) * f.d * sizeof(float));
  compare("after deletes");
  // A place's own descriptor finds it, with its exact score.
  auto self_mem = (*memory)->Search(&f.base[999 * f.d], 1, {});
  ASSERT_TRUE(self_mem.ok() && self_mem->size() == 1);
  EXPECT_EQ((*self_mem)[0].first, 1000u) << "memory";
  auto self = (*filed)->Search(&f.base[999 * f.d], 1, {});
  ASSERT_TRUE(self.ok() && self->size() == 1);
  EXPECT_EQ((*self)[0].first, 1000u);
  EXPECT_NEAR((*self)[0].second, 1.0, 1e-5);
  filed->reset();
  EXPECT_FALSE(std::filesystem::exists(path));
}

TEST(IndexTest, AnExactCopyThatCannotBeWrittenStaysInMemory) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  auto index = MapIndex::Create(f.d, s, IndexStorage{"/nonexistent-dir/x.vectors", 100});
  ASSERT_TRUE(index.ok());
  ASSERT_TRUE((*index)->Add(f.ids, f.base.data(), f.meta).ok());
  EXPECT_FALSE((*index)->exact_in_file());
  EXPECT_NE((*index)->TakeTrainingError().find("the exact copy stays in memory"),
            std::string::npos);
  auto hits = (*index)->Search(f.base.data(), 1, {});
  ASSERT_TRUE(hits.ok() && !hits->empty());
  EXPECT_EQ((*hits)[0].first, 1u);
}

// A bulk load (a start-up, in blocks) trains once, at its end, and answers as one Add of
// everything would.
TEST(IndexTest, ABulkAddTrainsOnceAtItsEnd) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nprobe = 4;
  auto bulk = MapIndex::Create(f.d, s);
  auto whole = MapIndex::Create(f.d, s);
  ASSERT_TRUE(bulk.ok() && whole.ok());
  ASSERT_TRUE((*whole)->Add(f.ids, f.base.data(), f.meta).ok());
  (*bulk)->BeginBulkAdd();
  for (std::size_t from = 0; from < f.ids.size(); from += 300) {
    const std::size_t to = std::min(f.ids.size(), from + 300);
    std::vector<uint64_t> ids(f.ids.begin() + from, f.ids.begin() + to);
    std::vector<IndexedMeta> meta(f.meta.begin() + from, f.meta.begin() + to);
    ASSERT_TRUE((*bulk)->Add(ids, f.base.data() + from * f.d, meta).ok());
    EXPECT_FALSE((*bulk)->trained_ann());  // 1,024 places passed: still no training
  }
  EXPECT_EQ((*bulk)->search_kind(), "exact");
  (*bulk)->EndBulkAdd();
  EXPECT_TRUE((*bulk)->trained_ann());
  // Trained on the same places, once: the same training, so the same answers.
  EXPECT_EQ((*bulk)->TrainingBytes().substr(32),
            (*whole)->TrainingBytes().substr(32));  // past the header
  auto queries = RandomUnit(20, f.d, 8);
  for (int q = 0; q < 20; ++q) {
    EXPECT_EQ(*(*bulk)->Search(&queries[q * f.d], 10, {}),
              *(*whole)->Search(&queries[q * f.d], 10, {}));
  }
}

// A bulk load told that more places come than its storage keeps in memory puts the exact copy
// in its file before the first of them (never holding those rows in memory), and answers as an
// index filled in memory does; told fewer, it keeps them in memory.
TEST(IndexTest, ABulkLoadPastTheMemoryBoundWritesTheExactCopyStraightToItsFile) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nprobe = 4;
  const std::string path =
      ::testing::TempDir() + "/bulk-exact-" + std::to_string(getpid()) + ".vectors";
  auto filed = MapIndex::Create(f.d, s, IndexStorage{path, 1500});
  auto small = MapIndex::Create(f.d, s, IndexStorage{path + ".small", 1500});
  auto memory = MapIndex::Create(f.d, s);
  ASSERT_TRUE(filed.ok() && small.ok() && memory.ok());
  (*filed)->BeginBulkAdd(f.ids.size());
  EXPECT_TRUE((*filed)->exact_in_file());
  EXPECT_EQ(std::filesystem::file_size(path), 0u);
  (*small)->BeginBulkAdd(1000);
  EXPECT_FALSE((*small)->exact_in_file());
  (*memory)->BeginBulkAdd(f.ids.size());
  for (auto* index : {filed->get(), memory->get()}) {
    for (std::size_t from = 0; from < f.ids.size(); from += 300) {
      const std::size_t to = std::min(f.ids.size(), from + 300);
      std::vector<uint64_t> ids(f.ids.begin() + from, f.ids.begin() + to);
      std::vector<IndexedMeta> meta(f.meta.begin() + from, f.meta.begin() + to);
      ASSERT_TRUE(index->Add(ids, f.base.data() + from * f.d, meta).ok());
    }
    index->EndBulkAdd();
  }
  EXPECT_FALSE((*memory)->exact_in_file());
  EXPECT_EQ(std::filesystem::file_size(path), f.ids.size() * f.d * sizeof(float));
  EXPECT_EQ((*memory)->memory_bytes() - (*filed)->memory_bytes(),
            f.ids.size() * f.d * sizeof(float));
  auto queries = RandomUnit(20, f.d, 9);
  for (int q = 0; q < 20; ++q) {
    EXPECT_EQ(*(*filed)->Search(&queries[q * f.d], 10, {}),
              *(*memory)->Search(&queries[q * f.d], 10, {}));
  }
}

// A bulk load beside a serving index writes its lists' entries to a staging file (memory
// holds none of its codes), answers nothing from them until they are read back (Materialize,
// or the first Search / Add), and then is the index a load in memory builds: the same lists,
// the same training, the same answers; the staging file is gone. With PCA as without.
TEST(IndexTest, AStagedBulkLoadIsTheIndexALoadInMemoryBuildsOnceMaterialised) {
  Fixture f;
  auto queries = RandomUnit(20, f.d, 13);
  for (int pca : {0, 16}) {
    SCOPED_TRACE(pca);
    MapSettings s;
    s.index_type = IndexType::kIvf;
    s.ivf_nprobe = 4;
    s.pca_dim = pca;
    const std::string path = ::testing::TempDir() + "/staged-" + std::to_string(getpid()) + "-" +
                             std::to_string(pca) + ".vectors";
    auto load = [&](MapIndex& index, bool beside) {
      index.BeginBulkAdd(f.ids.size(), beside);
      for (std::size_t from = 0; from < f.ids.size(); from += 300) {
        const std::size_t to = std::min(f.ids.size(), from + 300);
        std::vector<uint64_t> ids(f.ids.begin() + from, f.ids.begin() + to);
        std::vector<IndexedMeta> meta(f.meta.begin() + from, f.meta.begin() + to);
        ASSERT_TRUE(index.Add(ids, f.base.data() + from * f.d, meta).ok());
      }
      index.EndBulkAdd();
    };
    auto memory = MapIndex::Create(f.d, s, IndexStorage{path + ".m", 1500});
    auto staged = MapIndex::Create(f.d, s, IndexStorage{path, 1500});
    ASSERT_TRUE(memory.ok() && staged.ok());
    ASSERT_NO_FATAL_FAILURE(load(**memory, false));
    ASSERT_NO_FATAL_FAILURE(load(**staged, true));
    EXPECT_FALSE((*memory)->staged());
    EXPECT_FALSE(std::filesystem::exists(path + ".m.staged"));
    ASSERT_TRUE((*staged)->staged());
    // Each entry as its id (8 bytes) and its 8-bit code (one byte a dimension after PCA).
    const std::size_t code = pca > 0 ? pca : f.d;
    EXPECT_EQ(std::filesystem::file_size(path + ".staged"), f.ids.size() * (8 + code));
    EXPECT_FALSE((*staged)->trained_ann());
    EXPECT_GE((*memory)->memory_bytes() - (*staged)->memory_bytes(), f.ids.size() * (8 + code));
    (*staged)->Materialize();
    EXPECT_FALSE((*staged)->staged());
    EXPECT_TRUE((*staged)->trained_ann());
    EXPECT_FALSE(std::filesystem::exists(path + ".staged"));
    // The same centroids and quantiser, the same list for every place (past the 32-byte
    // headers, which carry when each was built).
    EXPECT_TRUE((*staged)->TrainingBytes().substr(32) == (*memory)->TrainingBytes().substr(32));
    if (pca == 0) {
      const std::string a = (*staged)->ListAssignmentBytes(), b = (*memory)->ListAssignmentBytes();
      ASSERT_EQ(a.size(), 32 + 12 * f.ids.size());
      EXPECT_TRUE(a.substr(32) == b.substr(32));
    }
    EXPECT_EQ((*staged)->memory_bytes(), (*memory)->memory_bytes());
    for (int q = 0; q < 20; ++q) {
      EXPECT_EQ(*(*staged)->Search(&queries[q * f.d], 10, {}),
                *(*memory)->Search(&queries[q * f.d], 10, {}));
    }
    EXPECT_EQ((*staged)->TakeTrainingError(), "");
    // The first query materialises a staged index by itself.
    auto lazy = MapIndex::Create(f.d, s, IndexStorage{path + ".l", 1500});
    ASSERT_NO_FATAL_FAILURE(load(**lazy, true));
    ASSERT_TRUE((*lazy)->staged());
    EXPECT_EQ(*(*lazy)->Search(&queries[0], 10, {}), *(*memory)->Search(&queries[0], 10, {}));
    EXPECT_FALSE((*lazy)->staged());
    // So does an add, which then lands in its list.
    auto added = MapIndex::Create(f.d, s, IndexStorage{path + ".a", 1500});
    ASSERT_NO_FATAL_FAILURE(load(**added, true));
    ASSERT_TRUE((*added)->staged());
    ASSERT_TRUE((*added)->Add({999999}, &queries[f.d], {{"s", 0}}).ok());
    EXPECT_FALSE((*added)->staged());
    auto top = (*added)->Search(&queries[f.d], 1, {});
    ASSERT_TRUE(top.ok());
    EXPECT_EQ((*top)[0].first, 999999u);
  }
}

// A staged load whose staging file cannot be made is built in memory; one whose staging file is
// lost before it is read back is built again in memory, says so, and answers the same.
TEST(IndexTest, AStagedLoadThatLosesItsFileIsBuiltInMemory) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nprobe = 4;
  const std::string path = ::testing::TempDir() + "/staged-lost-" + std::to_string(getpid());
  auto memory = MapIndex::Create(f.d, s);
  ASSERT_TRUE((*memory)->Add(f.ids, f.base.data(), f.meta).ok());
  auto queries = RandomUnit(10, f.d, 17);
  auto same = [&](MapIndex& index) {
    for (int q = 0; q < 10; ++q) {
      EXPECT_EQ(*index.Search(&queries[q * f.d], 10, {}),
                *(*memory)->Search(&queries[q * f.d], 10, {}));
    }
  };
  // The staging file's name is taken by a folder.
  std::filesystem::create_directories(path + "-a.vectors.staged");
  auto blocked = MapIndex::Create(f.d, s, IndexStorage{path + "-a.vectors", 1500});
  (*blocked)->BeginBulkAdd(f.ids.size(), true);
  ASSERT_TRUE((*blocked)->Add(f.ids, f.base.data(), f.meta).ok());
  (*blocked)->EndBulkAdd();
  EXPECT_FALSE((*blocked)->staged());
  EXPECT_TRUE((*blocked)->trained_ann());
  same(**blocked);
  std::filesystem::remove_all(path + "-a.vectors.staged");
  auto lost = MapIndex::Create(f.d, s, IndexStorage{path + "-b.vectors", 1500});
  (*lost)->BeginBulkAdd(f.ids.size(), true);
  ASSERT_TRUE((*lost)->Add(f.ids, f.base.data(), f.meta).ok());
  (*lost)->EndBulkAdd();
  ASSERT_TRUE((*lost)->staged());
  std::filesystem::remove(path + "-b.vectors.staged");
  (*lost)->Materialize();
  EXPECT_FALSE((*lost)->staged());
  EXPECT_TRUE((*lost)->trained_ann());
  EXPECT_THAT((*lost)->TakeTrainingError(), ::testing::HasSubstr("could not be read back"));
  same(**lost);
}

// The places' lists kept with the training: a fresh index given both puts every place in its
// list without searching the centroids and answers exactly as the trained one; lists it does
// not name (a place added since) are searched; lists of another training are refused; and
// they are really used (lists that put every place in one list answer otherwise).
TEST(IndexTest, KeptListAssignmentsBuildTheSameIndexWithoutSearchingTheCentroids) {
  Fixture f;
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nprobe = 4;
  auto trained = MapIndex::Create(f.d, s);
  ASSERT_TRUE((*trained)->Add(f.ids, f.base.data(), f.meta).ok());
  const std::string training = (*trained)->TrainingBytes();
  const std::string lists = (*trained)->ListAssignmentBytes();
  ASSERT_EQ(lists.size(), 32 + 12 * f.ids.size());
  auto queries = RandomUnit(40, f.d, 11);
  auto answers = [&](MapIndex& index) {
    std::vector<std::vector<std::pair<uint64_t, float>>> out;
    for (int q = 0; q < 40; ++q) out.push_back(*index.Search(&queries[q * f.d], 10, {}));
    return out;
  };
  const auto want = answers(**trained);
  // The lists name the first 1,900 places only: the last 100 are searched.
  std::string partial = lists.substr(0, 32 + 12 * 1900);
  const uint64_t count = 1900;
  std::memcpy(partial.data() + 24, &count, 8);
  for (const std::string& kept : {lists, partial}) {
    auto restarted = MapIndex::Create(f.d, s);
    ASSERT_TRUE((*restarted)->UseTraining(training).ok());
    ASSERT_TRUE((*restarted)->UseListAssignments(kept).ok());
    ASSERT_TRUE((*restarted)->Add(f.ids, f.base.data(), f.meta).ok());
    EXPECT_EQ(answers(**restarted), want);
    EXPECT_EQ((*restarted)->ListAssignmentBytes(), lists);
  }
  // Every place in list 0: another index, other answers (the lists were used).
  std::string one = lists;
  for (std::size_t i = 0; i < f.ids.size(); ++i) std::memset(one.data() + 32 + 12 * i + 8, 0, 4);
  auto lumped = MapIndex::Create(f.d, s);
  ASSERT_TRUE((*lumped)->UseTraining(training).ok());
  ASSERT_TRUE((*lumped)->UseListAssignments(one).ok());
  ASSERT_TRUE((*lumped)->Add(f.ids, f.base.data(), f.meta).ok());
  EXPECT_NE(answers(**lumped), want);
  // Without the training they were made under, or damaged: refused.
  auto bare = MapIndex::Create(f.d, s);
  EXPECT_EQ((*bare)->UseListAssignments(lists).code(), absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE((*bare)->UseTraining(training).ok());
  EXPECT_FALSE((*bare)->UseListAssignments(lists.substr(0, lists.size() - 1)).ok());
  std::string far = lists;
  const uint32_t big = 1u << 30;
  std::memcpy(far.data() + 32 + 8, &big, 4);
  EXPECT_FALSE((*bare)->UseListAssignments(far).ok());
}

// MapIndex::Prepare: the training a re-embedding makes from its staged rows before its switch
// is the one a build of those rows makes (every row sampled, or every n / train_n-th), with
// PCA and without; with its lists, an index loaded from the rows answers as the built one and
// searches no centroid; a scan that changes, fails, or settings with nothing to train.
TEST(IndexTest, ATrainingMadeAheadIsTheTrainingABuildOfTheSameRowsMakes) {
  Fixture f;
  auto queries = RandomUnit(40, f.d, 12);
  auto answers = [&](MapIndex& index) {
    std::vector<std::vector<std::pair<uint64_t, float>>> out;
    for (int q = 0; q < 40; ++q) out.push_back(*index.Search(&queries[q * f.d], 10, {}));
    return out;
  };
  int scans = 0;
  auto rows = [&](int n) {
    return [&, n](const MapIndex::RowVisitor& visit) {
      ++scans;
      for (int i = 0; i < n; ++i) visit(f.ids[i], &f.base[static_cast<std::size_t>(i) * f.d]);
      return absl::OkStatus();
    };
  };
  // The headers' bytes but their build time (TrainingBytes: 24-31; lists: 16-23).
  auto without = [](std::string bytes, std::size_t at) {
    return bytes.size() < at + 8 ? bytes : bytes.erase(at, 8);
  };
  for (int pca : {0, 16}) {
    // nlist 16: 1,024 of the 2,000 rows sampled; 0: about 4 sqrt(n) lists, every row.
    for (int nlist : {16, 0}) {
      SCOPED_TRACE(::testing::Message() << "pca " << pca << " nlist " << nlist);
      MapSettings s;
      s.index_type = IndexType::kIvf;
      s.ivf_nprobe = 2;  // few lists probed: another training would answer differently
      s.ivf_nlist = nlist;
      s.pca_dim = pca;
      auto built = MapIndex::Create(f.d, s);
      ASSERT_TRUE(built.ok());
      (*built)->BeginBulkAdd(f.ids.size());
      ASSERT_TRUE((*built)->Add(f.ids, f.base.data(), f.meta).ok());
      (*built)->EndBulkAdd();
      const std::string training = (*built)->TrainingBytes();
      ASSERT_FALSE(training.empty());
      scans = 0;
      auto prepared = MapIndex::Prepare(f.d, s, f.ids.size(), rows(f.n));
      ASSERT_TRUE(prepared.ok()) << prepared.status();
      EXPECT_EQ(scans, pca ? 1 : 2);  // the sample, then (without PCA) each row's list
      EXPECT_EQ(without(prepared->training, 24), without(training, 24));
      if (pca) {
        EXPECT_EQ(prepared->lists, "");
      } else {
        EXPECT_EQ(without(prepared->lists, 16), without((*built)->ListAssignmentBytes(), 16));
      }
      // Loaded with it: the built index's answers, under the prepared training.
      auto loaded = MapIndex::Create(f.d, s);
      ASSERT_TRUE((*loaded)->UseTraining(prepared->training).ok());
      if (!pca) {
        ASSERT_TRUE((*loaded)->UseListAssignments(prepared->lists).ok());
      }
      (*loaded)->BeginBulkAdd(f.ids.size());
      ASSERT_TRUE((*loaded)->Add(f.ids, f.base.data(), f.meta).ok());
      (*loaded)->EndBulkAdd();
      EXPECT_EQ(answers(**loaded), answers(**built));
      EXPECT_EQ((*loaded)->TrainingBytes(), prepared->training);  // not trained again
      EXPECT_NE((*loaded)->trained_at(), (*built)->trained_at());
    }
  }
  MapSettings s;
  s.index_type = IndexType::kIvf;
  s.ivf_nlist = 16;
  // The map grew meanwhile (rows 1,501-2,000 added after 1,500 were counted): the training of
  // the 1,500 it was made for, and a list for every row.
  auto first = MapIndex::Create(f.d, s);
  const std::vector<uint64_t> ids1500(f.ids.begin(), f.ids.begin() + 1500);
  const std::vector<IndexedMeta> meta1500(f.meta.begin(), f.meta.begin() + 1500);
  (*first)->BeginBulkAdd(1500);
  ASSERT_TRUE((*first)->Add(ids1500, f.base.data(), meta1500).ok());
  (*first)->EndBulkAdd();
  auto grew = MapIndex::Prepare(f.d, s, 1500, rows(f.n));
  ASSERT_TRUE(grew.ok()) << grew.status();
  EXPECT_EQ(without(grew->training, 24), without((*first)->TrainingBytes(), 24));
  EXPECT_EQ(grew->lists.size(), 32 + 12 * f.ids.size());
  // Rows went (places deleted meanwhile): trained on those sampled while they cover its lists.
  auto shrank = MapIndex::Prepare(f.d, s, f.ids.size(), rows(1000));
  ASSERT_TRUE(shrank.ok()) << shrank.status();
  EXPECT_FALSE(shrank->training.empty());
  EXPECT_EQ(shrank->lists.size(), 32 + 12 * 1000);
  auto gone = MapIndex::Prepare(f.d, s, f.ids.size(), rows(20));
  EXPECT_EQ(gone.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(gone.status().message()),
              ::testing::HasSubstr("20 read, 2000 expected, too few for 16 lists"));
  // The scan's own error is the answer.
  auto failing = MapIndex::Prepare(f.d, s, f.ids.size(), [](const MapIndex::RowVisitor&) {
    return absl::CancelledError("server stopping");
  });
  EXPECT_EQ(failing.status().code(), absl::StatusCode::kCancelled);
  // Nothing to train: below IVF's size, or another index type; the rows are not read.
  scans = 0;
  auto small = MapIndex::Prepare(f.d, s, 1000, rows(1000));
  ASSERT_TRUE(small.ok());
  EXPECT_TRUE(small->training.empty() && small->lists.empty());
  MapSettings flat;
  flat.index_type = IndexType::kFlat;
  auto none = MapIndex::Prepare(f.d, flat, f.ids.size(), rows(f.n));
  ASSERT_TRUE(none.ok());
  EXPECT_TRUE(none->training.empty());
  EXPECT_EQ(scans, 0);
}

// After a load every IVF list is at its exact size; a write to a full list grows it by an
// eighth (at least 8 entries), not double: writes to every list of a loaded map add about an
// eighth of the lists' bytes (doubling would add all of them). memory_bytes counts what the
// lists hold room for. The places written are found (every list probed: exact answers).
TEST(IndexTest, AWriteToAFullIvfListGrowsItByAnEighthNotTwofold) {
  Fixture f;
  const int loaded = 1800;
  for (int pca : {0, 16}) {
    SCOPED_TRACE(::testing::Message() << "pca " << pca);
    MapSettings s;
    s.index_type = IndexType::kIvf;
    s.ivf_nlist = 8;  // about 225 entries a list
    s.ivf_nprobe = 8;
    s.pca_dim = pca;
    auto index = MapIndex::Create(f.d, s);
    ASSERT_TRUE(index.ok());
    const std::vector<uint64_t> ids(f.ids.begin(), f.ids.begin() + loaded);
    const std::vector<IndexedMeta> meta(f.meta.begin(), f.meta.begin() + loaded);
    (*index)->BeginBulkAdd(loaded);
    ASSERT_TRUE((*index)->Add(ids, f.base.data(), meta).ok());
    (*index)->EndBulkAdd();
    const std::size_t before = (*index)->memory_bytes();
    // A list entry: its 8-bit code (one byte a dimension after PCA) and its id.
    const std::size_t entry = static_cast<std::size_t>(pca ? pca : f.d) + 8;
    for (int i = loaded; i < f.n; ++i) {
      ASSERT_TRUE(
          (*index)->Add({f.ids[i]}, &f.base[static_cast<std::size_t>(i) * f.d], {f.meta[i]}).ok());
    }
    // The exact copy and the metadata grow by their rows; the lists by what they make room for.
    const std::size_t exact_and_meta = static_cast<std::size_t>(f.n - loaded) * (f.d * 4 + 48 + 96);
    const std::size_t lists_now = (*index)->memory_bytes() - before - exact_and_meta;
    const std::size_t written = static_cast<std::size_t>(f.n - loaded) * entry;
    const std::size_t lists_loaded = static_cast<std::size_t>(loaded) * entry;
    EXPECT_GE(lists_now + 64 * entry, written);
    EXPECT_LE(lists_now, written + lists_loaded / 8 + 8 * 8 * entry) << "lists grew twofold?";
    for (int i = loaded; i < f.n; i += 37) {
      auto hit = (*index)->Search(&f.base[static_cast<std::size_t>(i) * f.d], 1, {});
      ASSERT_TRUE(hit.ok());
      ASSERT_EQ(hit->size(), 1u);
      EXPECT_EQ((*hit)[0].first, f.ids[i]);
    }
  }
}

TEST(IndexTest, IvfAndHnswRecallAgainstExact) {
  Fixture f;
  for (IndexType type : {IndexType::kIvf, IndexType::kHnsw}) {
    MapSettings s;
    s.index_type = type;
    s.ivf_nprobe = 32;
    auto index = MapIndex::Create(f.d, s);
    ASSERT_TRUE(index.ok());
    ASSERT_TRUE((*index)->Add(f.ids, f.base.data(), f.meta).ok());
    EXPECT_TRUE((*index)->trained_ann()) << type;
    // Queries near stored vectors: the ANN index should find their neighbourhoods.
    auto noise = RandomUnit(50, f.d, 3);
    std::set<uint64_t> all(f.ids.begin(), f.ids.end());
    int found = 0, total = 0;
    for (int q = 0; q < 50; ++q) {
      const std::vector<float> query = NoisyQuery(f, q * 37, 0.3f, &noise[q * f.d]);
      auto exact = BruteForce(f.base, f.n, f.d, query.data(), 10, all);
      auto hits = (*index)->Search(query.data(), 10, {});
      ASSERT_EQ(hits->size(), 10u);
      std::set<uint64_t> got;
      for (auto& h : *hits) got.insert(h.first);
      for (uint64_t id : exact) found += got.count(id);
      total += 10;
    }
    const double recall = static_cast<double>(found) / total;
    EXPECT_GT(recall, 0.75) << type;  // measured: ivf 0.812 (nprobe 32 of 178 lists), hnsw 0.994
    // Deletes: removed ids never come back.
    std::vector<uint64_t> gone;
    for (uint64_t i = 1; i <= 700; ++i) gone.push_back(i);
    (*index)->Remove(gone);
    for (int q = 0; q < 5; ++q) {
      auto hits = (*index)->Search(&f.base[q * f.d], 10, {});
      ASSERT_TRUE(hits.ok());
      for (auto& h : *hits) EXPECT_GT(h.first, 700u) << type;
    }
    EXPECT_EQ((*index)->size(), 1300u);
  }
}

// The default type: exact up to 8,191 places, IVF (nprobe >= 32, or >= 16 above 512-d) from
// 8,192 on, with the same top-1 as exact for revisit-like queries, filters still exact in what
// they admit.
class AutoIndexTest : public ::testing::TestWithParam<int> {};

TEST_P(AutoIndexTest, SwitchesFromExactToIvfAtItsThreshold) {
  const int n = 8192, d = GetParam();
  auto base = RandomUnit(n, d, 11);
  std::vector<uint64_t> ids;
  std::vector<IndexedMeta> meta;
  for (int i = 0; i < n; ++i) {
    ids.push_back(i + 1);
    meta.push_back({i % 2 ? "odd" : "even", static_cast<double>(i)});
  }
  ASSERT_EQ(MapSettings{}.index_type, IndexType::kAuto);
  auto index = MapIndex::Create(d, MapSettings{});
  ASSERT_TRUE(index.ok());
  std::vector<uint64_t> head(ids.begin(), ids.end() - 1);
  std::vector<IndexedMeta> head_meta(meta.begin(), meta.end() - 1);
  ASSERT_TRUE((*index)->Add(head, base.data(), head_meta).ok());
  EXPECT_EQ((*index)->search_kind(), "exact");
  EXPECT_FALSE((*index)->trained_ann());
  EXPECT_EQ((*index)->trained_at(), 0);
  // Exact: the float copy and ids (and the id map), plus the filter metadata (96 bytes and the
  // session each).
  const std::size_t exact_floats = static_cast<std::size_t>(n - 1) * (d * 4 + 8 + 40);
  EXPECT_GE((*index)->memory_bytes(), exact_floats + static_cast<std::size_t>(n - 1) * 96);
  EXPECT_LE((*index)->memory_bytes(), exact_floats + static_cast<std::size_t>(n - 1) * 150);
  const double before = absl::ToDoubleSeconds(absl::Now() - absl::UnixEpoch());
  ASSERT_TRUE(
      (*index)
          ->Add({ids.back()}, base.data() + static_cast<std::size_t>(n - 1) * d, {meta.back()})
          .ok());
  EXPECT_EQ((*index)->search_kind(), "ivf");
  EXPECT_EQ((*index)->type(), IndexType::kAuto);
  // Trained now; the IVF lists hold a byte per value (a quarter of the float copy), and the
  // centroids.
  EXPECT_GE((*index)->trained_at(), before - 1);
  EXPECT_LE((*index)->trained_at(), absl::ToDoubleSeconds(absl::Now() - absl::UnixEpoch()) + 1);
  EXPECT_GE((*index)->memory_bytes(), static_cast<std::size_t>(n) * (d * 4 + d));
  EXPECT_LT((*index)->memory_bytes(), static_cast<std::size_t>(n) * (d * 4 + d + 400) + (1u << 22));
  auto noise = RandomUnit(200, d, 12);
  std::set<uint64_t> all(ids.begin(), ids.end()), odd;
  for (uint64_t id : ids)
    if (id % 2 == 0) odd.insert(id);  // meta index id-1 odd
  int same = 0;
  QueryFilter only_odd;
  only_odd.include_sessions = {"odd"};
  for (int q = 0; q < 200; ++q) {
    std::vector<float> query(d);
    double norm = 0;
    const std::size_t src = static_cast<std::size_t>((q * 41) % n) * d;
    for (int j = 0; j < d; ++j)
      norm += std::pow(query[j] = base[src + j] + 0.25f * noise[q * d + j], 2);
    for (float& v : query) v /= static_cast<float>(std::sqrt(norm));
    auto exact = BruteForce(base, n, d, query.data(), 1, all);
    auto hits = (*index)->Search(query.data(), 1, {});
    ASSERT_TRUE(hits.ok() && hits->size() == 1u);
    same += (*hits)[0].first == exact[0];
    auto filtered = (*index)->Search(query.data(), 5, only_odd);
    ASSERT_TRUE(filtered.ok());
    ASSERT_EQ(filtered->size(), 5u);
    for (auto& h : *filtered) EXPECT_TRUE(odd.count(h.first)) << h.first;
  }
  EXPECT_GE(same, 196);
  // nprobe below the floor is raised; a bad value is still refused with its name.
  MapSettings bad;
  bad.ivf_nprobe = 0;
  auto refused = MapIndex::Create(d, bad);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.status().message().find("ivf_nprobe"), std::string::npos);
}

INSTANTIATE_TEST_SUITE_P(Dims, AutoIndexTest, ::testing::Values(24, 600));

TEST(IndexTest, SettingsValidated) {
  MapSettings s;
  s.index_type = IndexType::kHnsw;
  s.hnsw_m = 1;
  EXPECT_FALSE(MapIndex::Create(8, s).ok());
  s.index_type = IndexType::kIvf;
  s.pca_dim = 9;
  EXPECT_FALSE(MapIndex::Create(8, s).ok());
}

// Names are parsed at the edges; each name round-trips, anything else is refused naming the field
// and every name expected.
TEST(IndexTest, TypeAndPipelineNames) {
  for (IndexType t : kIndexTypes) EXPECT_EQ(*ParseIndexType(IndexTypeName(t), "f"), t);
  for (Pipeline p : kPipelines) EXPECT_EQ(*ParsePipeline(PipelineName(p), "f"), p);
  EXPECT_EQ(IndexTypeName(IndexType::kHnsw), std::string("hnsw"));
  EXPECT_EQ(PipelineName(Pipeline::kBevDisc), std::string("bev-disc"));
  auto bad = ParseIndexType("lsh", "settings.index_type");
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(bad.status().message(), "settings.index_type 'lsh'; expected auto, flat, hnsw or ivf");
  auto bad_pipeline = ParsePipeline("BEV", "settings.pipeline");
  ASSERT_FALSE(bad_pipeline.ok());
  EXPECT_EQ(bad_pipeline.status().message(),
            "settings.pipeline 'BEV'; expected pnv, bev or bev-disc");
}

}  // namespace
}  // namespace hitpr::server
