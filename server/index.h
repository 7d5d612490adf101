#pragma once

// One FAISS index per map: inner product on unit descriptors (= 1 - squared L2 / 2).
// Types: "flat" (exact), "hnsw" (HNSW graph; deletes are tombstones until 25 % of the graph is
// dead, then it is rebuilt), "ivf" (inverted lists of 8-bit scalar-quantised codes, a quarter
// of a float copy, optionally after PCA, the candidates re-ranked from the exact floats; exact
// until the map
// has 1,024 places, then trained on the map's own descriptors and re-trained each time the map
// has grown 4x since; a training can be kept across restarts: TrainingBytes / UseTraining), "auto"
// (the default: exact until 8,192 places, where a flat scan starts to cost milliseconds, then ivf
// probing at least 32 lists at 512-d or fewer and 16 above: AutoMinNprobe in index.cc). ANN types
// keep an exact copy for re-ranking, rebuilds and filters that the ANN candidates cannot
// satisfy; filtered exact search tests the filter during its one scan. An IVF map past
// IndexStorage::exact_in_memory_max places keeps that copy in a file instead (IndexStorage), so
// that memory holds its 8-bit codes only. IVF codes and exact copies are scanned by the
// project's own vectorised loops (ivf_scan.h), not FAISS's. Thread safety: searches take a shared
// lock, mutations an exclusive one. FAISS types stop here (pimpl).

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "server/types.h"

namespace hitpr::server {

struct IndexedMeta {
  std::string session;
  double timestamp = 0;
};

// Where the exact copy of an IVF map ("ivf", "auto") lives: in memory up to exact_in_memory_max
// places, then in `exact_file` (float rows, read back with pread: the kernel's page cache
// holds what fits, outside the process). The file is a cache of the store: the index creates
// it, and removes it when it is destroyed. Empty path or 0: always in memory.
struct IndexStorage {
  std::string exact_file;
  std::size_t exact_in_memory_max = 0;
};

class MapIndex {
 public:
  static absl::StatusOr<std::unique_ptr<MapIndex>> Create(int dim, const MapSettings& settings,
                                                          const IndexStorage& storage = {});
  ~MapIndex();

  // `vectors`: [ids.size(), dim] unit-norm descriptors. Ids already present are skipped (so
  // that applying a change twice changes nothing). InvalidArgument (and nothing added) when a
  // value is not finite.
  absl::Status Add(const std::vector<uint64_t>& ids, const float* vectors,
                   const std::vector<IndexedMeta>& meta);
  // Between these, Add only keeps the descriptors (and moves them to the file when due); the ANN
  // structure is built once, by EndBulkAdd: a map loaded from the store in blocks trains once.
  // `expected`: the places about to come; past the storage's exact_in_memory_max the exact
  // copy goes to its file before the first of them, so that a load never holds the first
  // exact_in_memory_max rows in memory (and their growth by doubling) beside a serving index.
  // `beside_serving`: the load happens while another index of the map serves (a rebuild, a
  // re-embedding's switch). An IVF index with an exact file (IndexStorage) then writes its
  // lists' entries to a staging file beside it instead of memory, and reads them back into
  // lists of their exact sizes on Materialize (or on the first Search, Add or Remove), once
  // the caller has let the serving index go: the two never hold their codes together.
  void BeginBulkAdd(std::size_t expected = 0, bool beside_serving = false);
  void EndBulkAdd();
  // A staged build's lists read back (a no-op otherwise); a failure to read them builds them
  // in memory (reported by TakeTrainingError).
  void Materialize();
  bool staged() const;  // built by a staged bulk load, not yet materialised
  // The exact copy is in its file (IndexStorage).
  bool exact_in_file() const;
  // Removes the ids that exist; returns how many did.
  std::size_t Remove(const std::vector<uint64_t>& ids);

  // The k best places that pass `filter`, best first: (id, inner product). Fewer than k only
  // when fewer than k places pass the filter.
  absl::StatusOr<std::vector<std::pair<uint64_t, float>>> Search(const float* query, int k,
                                                                 const QueryFilter& filter) const;

  std::size_t size() const;
  int dim() const;
  IndexType type() const;
  std::vector<uint64_t> Ids() const;  // sorted
  bool trained_ann() const;           // ivf: trained; hnsw: graph present
  // Resident bytes of the index, estimated from what it holds (the exact float copy, the
  // filter metadata, the ANN structure's vectors, links and centroids).
  std::size_t memory_bytes() const;
  // Unix seconds of the last ANN (re)build or training; 0 while the map is searched exactly.
  double trained_at() const;
  std::string search_kind() const;  // what answers queries now: "exact", "ivf" or "hnsw"
  // The text of the last failed ANN (re)training since the previous call, or empty. A failed
  // training never fails Add: the index answers exactly (as flat) until a later training,
  // retried once the map has doubled, succeeds.
  std::string TakeTrainingError();

  // The IVF training (coarse centroids, scalar-quantiser ranges, PCA), without the lists, as
  // bytes to keep across restarts; empty while there is none (exact search, flat, hnsw).
  std::string TrainingBytes() const;
  // Uses a kept training instead of training again the next time the IVF structure is built
  // (the first Add of a map loaded from the store), unless the map has grown 4x since it was
  // made; the search is then the one the training gave before the restart. InvalidArgument
  // (and nothing kept) when the bytes are not a training of this index's type and sizes.
  absl::Status UseTraining(const std::string& bytes);
  // The inverted list each place is in, under the current IVF training (no PCA), as bytes to
  // keep across restarts; empty where there is none. UseListAssignments, after UseTraining of
  // the training they were made under, lets the next build put those places in those lists
  // without searching the centroids (what a fresh search would give: the same training, the
  // same descriptors); places it does not name are searched as before, and ones it names that
  // are gone are ignored. InvalidArgument (nothing kept) for bytes of another training.
  std::string ListAssignmentBytes() const;
  absl::Status UseListAssignments(const std::string& bytes);

  // A training made ahead of a build, from the rows the build will hold, so that the build
  // trains nothing: a re-embedding trains its new index from its staged descriptors while the
  // map serves, instead of in its switch with the map's writers held off. `training` is what
  // a build of these `n` rows of `dim` would train (the same rows sampled, the same
  // k-means), as TrainingBytes; `lists`, without PCA, each row's list under it, as
  // ListAssignmentBytes. Hand them to UseTraining and UseListAssignments of the index the
  // rows then go into. `scan(visit)` calls visit(id, row) for every row, in the order the
  // build adds them (a load from the store: id order); it is called twice, and an error it
  // returns is returned. The map may change meanwhile: rows after the first n are not sampled
  // (their lists are made); where fewer than n come, the training is made on the rows sampled
  // (FailedPrecondition when fewer than its lists). Both empty where these settings build no
  // trained structure at n rows (flat, hnsw, IVF below its size).
  struct Prepared {
    std::string training, lists;
  };
  using RowVisitor = std::function<void(uint64_t id, const float* row)>;
  using RowScan = std::function<absl::Status(const RowVisitor& visit)>;
  static absl::StatusOr<Prepared> Prepare(int dim, const MapSettings& settings, std::size_t n,
                                          const RowScan& scan);

 private:
  struct Impl;
  explicit MapIndex(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace hitpr::server
