#include "server/index.h"

#include <faiss/IndexFlat.h>
#include <faiss/IndexHNSW.h>
#include <faiss/IndexIDMap.h>
#include <faiss/IndexIVFFlat.h>
#include <faiss/IndexPreTransform.h>
#include <faiss/IndexScalarQuantizer.h>
#include <faiss/VectorTransform.h>
#include <faiss/impl/AuxIndexStructures.h>
#include <faiss/impl/IDSelector.h>
#include <faiss/impl/io.h>
#include <faiss/index_io.h>
#include <faiss/invlists/InvertedLists.h>
#include <fcntl.h>
#include <malloc.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <functional>
#include <memory>
#include <shared_mutex>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/ivf_scan.h"

namespace hitpr::server {

using idx_t = faiss::Index::idx_t;

namespace {

// "auto": exact while a flat scan is cheap, IVF from this many places on. A flat scan of 8,192
// 256-d descriptors takes a few ms on the 2-core reference machine; IVF with nprobe 32 keeps
// 100,000 places at about 2 ms with the exact top-1 on 200/200 real loop-closure queries and
// 0.99 of random ones (README, index figures); wider descriptors probe fewer lists.
constexpr std::size_t kAutoIvfAt = 8192;
// An IVF query scans nprobe lists of dim-wide vectors. Above 512-d (the shipped 1,624-d
// descriptor) nprobe 16 keeps 100,000 places at a p99 of 3.6 ms with the exact top-1 on
// 200/200 real revisit queries, where 32 took 5.3 ms (docs/benchmarks.md, "Search").
int AutoMinNprobe(int dim) { return dim > 512 ? 16 : 32; }

// Candidates re-ranked from the exact copy when the IVF codes come after PCA: at 100 k places
// of the 1,624-d descriptor with pca_dim 512, the 20 of 4k + 16 gave the exact top-1 on 184 of
// 200 queries, 128 on 199 (as without PCA), at 2.0 ms median against 4.9 ms without PCA
// (hitpr-server-bench scale --pca-dim 512; docs/benchmarks.md, "Scale").
constexpr idx_t kPcaRerank = 128;

bool IvfFamily(IndexType type) { return type == IndexType::kIvf || type == IndexType::kAuto; }

double NowSeconds() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

bool Unfiltered(const QueryFilter& f) {
  return f.include_sessions.empty() && f.exclude_sessions.empty() && !f.min_timestamp &&
         !f.max_timestamp;
}

// IVF types: the size from which the ANN structure exists.
std::size_t IvfMinPlacesFor(const MapSettings& settings) {
  return settings.index_type == IndexType::kAuto ? kAutoIvfAt : 1024;
}

// The untrained IVF structure a build makes for n rows: nlist from n unless the settings name
// it, 8-bit scalar-quantised codes, PCA first where the settings ask. `ivf` receives its IVF
// part (owned by the returned index).
std::unique_ptr<faiss::Index> NewIvfStructure(int dim, const MapSettings& settings, idx_t n,
                                              faiss::IndexIVFScalarQuantizer** ivf) {
  const int nlist =
      settings.ivf_nlist > 0
          ? settings.ivf_nlist
          : std::clamp(static_cast<int>(4 * std::sqrt(static_cast<double>(n))), 16, 65536);
  const int d = settings.pca_dim > 0 ? settings.pca_dim : dim;
  auto* quantizer = new faiss::IndexFlatIP(d);
  // 8-bit scalar-quantised codes (a quarter of a float copy); the candidates are re-ranked
  // with the exact copy's floats (Search), so the order returned is exact.
  *ivf = new faiss::IndexIVFScalarQuantizer(quantizer, d, nlist, faiss::ScalarQuantizer::QT_8bit,
                                            faiss::METRIC_INNER_PRODUCT);
  (*ivf)->own_fields = true;
  std::unique_ptr<faiss::Index> owned(*ivf);
  if (settings.pca_dim > 0) {
    auto* pca = new faiss::PCAMatrix(dim, settings.pca_dim);
    auto* pre = new faiss::IndexPreTransform(pca, owned.release());
    pre->own_fields = true;
    owned.reset(pre);
  }
  return owned;
}

// How many of n rows a build trains on: at most 64 points per list (FAISS's own guidance tops
// out at 256), and at most 512 MB of them as floats unless that leaves fewer than 39 per list
// (where FAISS's k-means warns): at 1 M places of 1,624-d, 156,000 rows for 4,000 lists (1 GB
// as floats, held at 16 bits: 507 MB). The rows are spread evenly over the map, not its first
// ones: row i * n / train_n, i < train_n.
idx_t IvfTrainRows(idx_t n, std::size_t nlist, int dim) {
  const std::size_t row = static_cast<std::size_t>(dim) * sizeof(float);
  const idx_t cap = std::max<idx_t>(static_cast<idx_t>(nlist) * 39,
                                    static_cast<idx_t>((std::size_t{512} << 20) / row));
  return std::min<idx_t>({n, static_cast<idx_t>(nlist) * 64, cap});
}

// The header of the training bytes (MapIndex::TrainingBytes): magic, the size it was trained
// at, when, the descriptor size and the PCA size; then FAISS's own serialisation of the index
// without its lists.
constexpr char kTrainingMagic[4] = {'H', 'P', 'T', '1'};
struct TrainingHeader {
  char magic[4];
  uint32_t dim, pca_dim;
  uint64_t trained_at;
  double built_at;
};

// `outer` must hold no entries (its lists empty). Empty on a FAISS failure.
std::string SerializeTraining(const faiss::Index* outer, int dim, int pca_dim,
                              std::size_t trained_at, double built_at) {
  try {
    faiss::VectorIOWriter w;
    faiss::write_index(outer, &w);
    TrainingHeader h{};
    std::memcpy(h.magic, kTrainingMagic, 4);
    h.dim = static_cast<uint32_t>(dim);
    h.pca_dim = static_cast<uint32_t>(pca_dim);
    h.trained_at = trained_at;
    h.built_at = built_at;
    std::string out(sizeof(h), '\0');
    std::memcpy(out.data(), &h, sizeof(h));
    out.append(reinterpret_cast<const char*>(w.data.data()), w.data.size());
    return out;
  } catch (const std::exception&) {
    return "";
  }
}

// The header of the list assignments (MapIndex::ListAssignmentBytes): magic, the training they
// belong to (trained_at, built_at), the pair count; then (uint64 id, uint32 list) pairs sorted
// by id.
constexpr char kListsMagic[4] = {'H', 'P', 'L', '1'};
struct ListsHeader {
  char magic[4];
  uint32_t reserved;
  uint64_t trained_at;
  double built_at;
  uint64_t count;
};

std::string SerializeLists(const std::vector<std::pair<uint64_t, uint32_t>>& sorted,
                           std::size_t trained_at, double built_at) {
  ListsHeader h{};
  std::memcpy(h.magic, kListsMagic, 4);
  h.trained_at = trained_at;
  h.built_at = built_at;
  h.count = sorted.size();
  std::string out(sizeof(h) + 12 * sorted.size(), '\0');
  std::memcpy(out.data(), &h, sizeof(h));
  char* at = out.data() + sizeof(h);
  for (const auto& [id, list] : sorted) {
    std::memcpy(at, &id, 8);
    std::memcpy(at + 8, &list, 4);
    at += 12;
  }
  return out;
}

// The bytes of IVF list buffers let go by growth since the last malloc_trim (AddToIvf).
std::atomic<std::size_t> released_list_bytes{0};
constexpr std::size_t kTrimAfterReleased = std::size_t{64} << 20;

// Adds rows to an IVF structure (after its PCA, where there is one) as add_with_ids does, but
// a full list grows by an eighth of its entries (at least 8) instead of doubling: a load or a
// rebuild leaves every list at its exact size, and the first write to each would double it,
// up to as much again as every code (1.6 GB at a million places of the 1,624-d descriptor).
// The buffers a growth lets go (hundreds of KB each at a million places) stay in glibc's
// arenas as holes the next, larger buffer does not fit: with writes going on, a million-place
// map's resident memory grew by about 1 MB a write (1.2 GB over a re-embedding's switch).
// Every 64 MB of them, malloc_trim gives their pages back.
void AddToIvf(faiss::Index& ann, idx_t n, const float* x, const idx_t* ids) {
  auto* pre = dynamic_cast<faiss::IndexPreTransform*>(&ann);
  auto* ivf = dynamic_cast<faiss::IndexIVF*>(pre ? pre->index : &ann);
  auto* array = ivf ? dynamic_cast<faiss::ArrayInvertedLists*>(ivf->invlists) : nullptr;
  if (array == nullptr || n <= 0) {
    ann.add_with_ids(n, x, ids);
    return;
  }
  const float* xt = pre ? pre->apply_chain(n, x) : x;
  std::unique_ptr<const float[]> transformed(xt != x ? xt : nullptr);
  std::vector<idx_t> lists(static_cast<std::size_t>(n));
  ivf->quantizer->assign(n, xt, lists.data());
  std::unordered_map<idx_t, std::size_t> more;
  for (idx_t l : lists) {
    if (l >= 0) ++more[l];
  }
  for (const auto& [l, k] : more) {
    std::vector<idx_t>& list_ids = array->ids[static_cast<std::size_t>(l)];
    const std::size_t need = list_ids.size() + k;
    if (need <= list_ids.capacity()) continue;
    const std::size_t room = need + std::max<std::size_t>(8, list_ids.size() / 8);
    std::vector<uint8_t>& codes = array->codes[static_cast<std::size_t>(l)];
    released_list_bytes += list_ids.capacity() * sizeof(idx_t) + codes.capacity();
    list_ids.reserve(room);
    codes.reserve(room * array->code_size);
  }
  ivf->add_core(n, xt, ids, lists.data());
  if (pre) pre->ntotal = ivf->ntotal;
  if (released_list_bytes.load() >= kTrimAfterReleased) {
    released_list_bytes = 0;
    malloc_trim(0);
  }
}

}  // namespace

// The exact copy of a map's descriptors, by position: in memory (a flat FAISS index), or in a
// file of float rows that is read back with pread (MoveToFile), so that a large IVF map keeps
// only its 8-bit codes in memory; the kernel's page cache holds what fits, outside the
// process. The file is a cache of the store, made again at every start and removed with the
// index. Removing a place moves the last row into its place, as FAISS's flat index does.
class ExactCopy {
 public:
  explicit ExactCopy(int dim) : dim_(dim) {
    auto* flat = new faiss::IndexFlatIP(dim);
    memory_ = std::make_unique<faiss::IndexIDMap2>(flat);
    memory_->own_fields = true;
  }
  ~ExactCopy() {
    if (fd_ >= 0) {
      ::close(fd_);
      ::unlink(path_.c_str());
    }
  }

  idx_t size() const { return memory_ ? memory_->ntotal : static_cast<idx_t>(ids_.size()); }
  bool on_disk() const { return fd_ >= 0; }
  const std::string& path() const { return path_; }
  // Position -> place id.
  const std::vector<idx_t>& ids() const { return memory_ ? memory_->id_map : ids_; }
  std::size_t row_bytes() const { return static_cast<std::size_t>(dim_) * sizeof(float); }
  // Resident bytes: the floats in memory, or the id maps of a file.
  std::size_t memory_bytes() const {
    const std::size_t n = static_cast<std::size_t>(size());
    return on_disk() ? n * (8 + 40) : n * (row_bytes() + 8 + 40);
  }

  void Add(idx_t n, const float* vectors, const idx_t* ids) {
    if (memory_) {
      memory_->add_with_ids(n, vectors, ids);
      return;
    }
    WriteRows(static_cast<idx_t>(ids_.size()), n, vectors);
    for (idx_t i = 0; i < n; ++i) {
      pos_[ids[i]] = static_cast<idx_t>(ids_.size());
      ids_.push_back(ids[i]);
    }
  }

  std::size_t Remove(const std::vector<idx_t>& ids) {
    if (memory_) {
      faiss::IDSelectorBatch sel(ids.size(), ids.data());
      return memory_->remove_ids(sel);
    }
    std::size_t removed = 0;
    std::vector<float> row(static_cast<std::size_t>(dim_));
    for (idx_t id : ids) {
      auto it = pos_.find(id);
      if (it == pos_.end()) continue;
      const idx_t at = it->second, last = static_cast<idx_t>(ids_.size()) - 1;
      pos_.erase(it);
      if (at != last) {
        ReadRows(last, 1, row.data());
        WriteRows(at, 1, row.data());
        ids_[at] = ids_[last];
        pos_[ids_[at]] = at;
      }
      ids_.pop_back();
      ++removed;
    }
    if (removed && ::ftruncate(fd_, static_cast<off_t>(ids_.size() * row_bytes())) != 0) {
      throw std::runtime_error("exact copy: ftruncate " + path_ + ": " + std::strerror(errno));
    }
    return removed;
  }

  void Reconstruct(idx_t id, float* out) const {
    if (memory_) {
      memory_->reconstruct(id, out);
      return;
    }
    auto it = pos_.find(id);
    if (it == pos_.end()) throw std::runtime_error("exact copy: no place " + std::to_string(id));
    ReadRows(it->second, 1, out);
  }
  // Rows [from, from + n) by position.
  void ReconstructRange(idx_t from, idx_t n, float* out) const {
    if (memory_) {
      memory_->index->reconstruct_n(from, n, out);
      return;
    }
    ReadRows(from, n, out);
  }

  // The k best positions that pass `sel` (null: all), by one scan: (inner product, position).
  // The rows are scored with DotFloats (ivf_scan.h), vectorised for the CPU at hand: FAISS's
  // baseline build scores a single query one float at a time.
  void Search(const float* query, idx_t k, const faiss::IDSelector* sel, float* dist,
              idx_t* pos) const {
    // A min-heap of the best k, scanned in blocks of rows (read from the file, or in place).
    std::vector<std::pair<float, idx_t>> heap;
    auto worse = [](const auto& a, const auto& b) { return a.first > b.first; };
    constexpr idx_t kBlock = 4096;
    const float* in_memory =
        memory_ ? dynamic_cast<const faiss::IndexFlat&>(*memory_->index).get_xb() : nullptr;
    std::vector<float> rows(in_memory ? 0 : static_cast<std::size_t>(kBlock) * dim_);
    const idx_t total = size();
    for (idx_t from = 0; from < total; from += kBlock) {
      const idx_t n = std::min(kBlock, total - from);
      const float* block = in_memory ? in_memory + from * dim_ : rows.data();
      if (!in_memory) ReadRows(from, n, rows.data());
      for (idx_t i = 0; i < n; ++i) {
        if (sel && !sel->is_member(from + i)) continue;
        const float score = DotFloats(query, block + i * dim_, dim_);
        if (static_cast<idx_t>(heap.size()) < k) {
          heap.emplace_back(score, from + i);
          std::push_heap(heap.begin(), heap.end(), worse);
        } else if (score > heap.front().first) {
          std::pop_heap(heap.begin(), heap.end(), worse);
          heap.back() = {score, from + i};
          std::push_heap(heap.begin(), heap.end(), worse);
        }
      }
    }
    std::sort_heap(heap.begin(), heap.end(), worse);  // best first
    for (idx_t i = 0; i < k; ++i) {
      dist[i] = i < static_cast<idx_t>(heap.size()) ? heap[i].first : -1e30f;
      pos[i] = i < static_cast<idx_t>(heap.size()) ? heap[i].second : -1;
    }
  }

  // Moves the rows to a new file at `path` (and the id maps out of FAISS); the floats leave
  // memory.
  void MoveToFile(const std::string& path) {
    if (!memory_) return;
    const int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_TRUNC | O_CLOEXEC, 0600);
    if (fd < 0) throw std::runtime_error("exact copy: open " + path + ": " + std::strerror(errno));
    fd_ = fd;
    path_ = path;
    const idx_t n = memory_->ntotal;
    constexpr idx_t kBlock = 8192;
    std::vector<float> rows(static_cast<std::size_t>(kBlock) * dim_);
    try {
      for (idx_t from = 0; from < n; from += kBlock) {
        const idx_t m = std::min(kBlock, n - from);
        memory_->index->reconstruct_n(from, m, rows.data());
        WriteRows(from, m, rows.data());
      }
    } catch (...) {
      ::close(fd_);
      ::unlink(path_.c_str());
      fd_ = -1;
      throw;
    }
    ids_ = memory_->id_map;
    pos_.reserve(ids_.size());
    for (std::size_t i = 0; i < ids_.size(); ++i) pos_[ids_[i]] = static_cast<idx_t>(i);
    memory_.reset();
  }

 private:
  void WriteRows(idx_t from, idx_t n, const float* rows) const {
    Transfer(from, n, const_cast<float*>(rows), /*write=*/true);
  }
  void ReadRows(idx_t from, idx_t n, float* rows) const { Transfer(from, n, rows, false); }
  // pwrite / pread of rows [from, from + n), retried until whole.
  void Transfer(idx_t from, idx_t n, float* rows, bool write) const {
    char* p = reinterpret_cast<char*>(rows);
    std::size_t left = static_cast<std::size_t>(n) * row_bytes();
    off_t at = static_cast<off_t>(from) * static_cast<off_t>(row_bytes());
    while (left > 0) {
      const ssize_t done = write ? ::pwrite(fd_, p, left, at) : ::pread(fd_, p, left, at);
      if (done < 0 && errno == EINTR) continue;
      if (done <= 0) {
        throw std::runtime_error(std::string("exact copy: ") + (write ? "write " : "read ") +
                                 path_ + ": " + std::strerror(errno));
      }
      p += done;
      left -= static_cast<std::size_t>(done);
      at += done;
    }
  }

  int dim_;
  std::unique_ptr<faiss::IndexIDMap2> memory_;  // null once in a file
  int fd_ = -1;
  std::string path_;
  std::vector<idx_t> ids_;                // file: position -> id
  std::unordered_map<idx_t, idx_t> pos_;  // file: id -> position
};

struct MapIndex::Impl {
  int dim = 0;
  MapSettings settings;
  mutable std::shared_mutex mu;
  // Exact copy: the only index of "flat"; storage, re-ranking and fallback for the ANN types.
  std::unique_ptr<ExactCopy> exact;
  IndexStorage storage;
  bool bulk = false;                        // BeginBulkAdd: the ANN structure waits for EndBulkAdd
  std::unique_ptr<faiss::Index> ann;        // hnsw (in an IndexIDMap2) / ivf (ids in its lists)
  std::unordered_set<uint64_t> tombstones;  // hnsw: deleted but still in the graph
  std::size_t trained_at = 0;               // ivf: size when last trained
  std::size_t retry_at = 0;                 // ivf: after a failed training, the size to retry at
  std::string training_error;               // the last failed (re)training, until taken
  // A training kept across a restart (UseTraining), used by the next IVF build instead of
  // training again; its trained_at size and built_at time.
  std::unique_ptr<faiss::Index> kept_training;
  std::size_t kept_trained_at = 0;
  double kept_built_at = 0;
  double built_at = 0;  // unix seconds of the last ANN (re)build; 0: none
  // The inverted list of each place under the kept training (UseListAssignments), sorted by
  // id: a build from that training takes them instead of searching the centroids again.
  std::vector<std::pair<idx_t, idx_t>> kept_lists;
  // A bulk load beside a serving index (BeginBulkAdd's beside_serving): the file the IVF
  // lists' entries go to instead of memory (`stage_file`, set until EndBulkAdd), then the
  // built structure without its entries (`staged`, its IVF part `staged_ivf`) and each
  // entry's list in file order, until MaterializeLocked reads the entries back into lists
  // of their exact sizes. While staged, `ann` is null.
  std::string stage_file;
  std::string staged_file;
  std::unique_ptr<faiss::Index> staged;
  faiss::IndexIVFScalarQuantizer* staged_ivf = nullptr;
  std::vector<idx_t> staged_lists;

  ~Impl() { DropStaged(); }

  void DropStaged() {
    staged.reset();
    staged_ivf = nullptr;
    std::vector<idx_t>().swap(staged_lists);
    if (!staged_file.empty()) std::remove(staged_file.c_str());
    staged_file.clear();
  }
  // The ANN structure's bytes: per vector it holds, and fixed (centroids, PCA matrix).
  std::size_t ann_bytes_per_vector = 0, ann_fixed_bytes = 0;
  std::unordered_map<uint64_t, IndexedMeta> meta;
  // The filter metadata's bytes (MetaBytes of each entry), kept as entries come and go.
  std::size_t meta_bytes = 0;
  // An entry, its session string and the hash table's node.
  static std::size_t MetaBytes(const IndexedMeta& m) { return 96 + m.session.capacity(); }

  // IVF types: the size from which the ANN structure exists.
  std::size_t IvfMinPlaces() const { return IvfMinPlacesFor(settings); }

  bool Passes(uint64_t id, const QueryFilter& f) const {
    if (tombstones.count(id)) return false;
    auto it = meta.find(id);
    if (it == meta.end()) return false;
    const IndexedMeta& m = it->second;
    if (!f.include_sessions.empty() &&
        std::find(f.include_sessions.begin(), f.include_sessions.end(), m.session) ==
            f.include_sessions.end()) {
      return false;
    }
    if (std::find(f.exclude_sessions.begin(), f.exclude_sessions.end(), m.session) !=
        f.exclude_sessions.end()) {
      return false;
    }
    if (f.min_timestamp && m.timestamp < *f.min_timestamp) return false;
    if (f.max_timestamp && m.timestamp > *f.max_timestamp) return false;
    return true;
  }

  // An IVF map past storage.exact_in_memory_max places keeps its exact copy in the file
  // storage.exact_file (ExactCopy::MoveToFile).
  // A failure (the file cannot be written) keeps the copy in memory, recorded in
  // training_error, and is not tried again.
  // `coming`: places about to be added (BeginBulkAdd), counted as if they were there.
  void MaybeMoveExactToFile(std::size_t coming = 0) {
    if (exact->on_disk() || storage.exact_file.empty() || storage.exact_in_memory_max == 0 ||
        !IvfFamily(settings.index_type) ||
        static_cast<std::size_t>(exact->size()) + coming <= storage.exact_in_memory_max) {
      return;
    }
    try {
      exact->MoveToFile(storage.exact_file);
    } catch (const std::exception& e) {
      training_error = absl::StrCat("the exact copy stays in memory: ", e.what());
      storage.exact_in_memory_max = 0;
    }
  }

  // Rebuilds the ANN structure; a failure (FAISS throws) leaves none, so the map is searched
  // exactly, and is recorded in training_error.
  // `fitted`: the lists give back their growth slack afterwards (a bulk load, after which a map
  // mostly answers; a map growing by Adds would only grow them again, by doubling).
  void RebuildAnnOrFallBack(bool fitted = false) {
    try {
      RebuildAnn(fitted);
      retry_at = 0;
    } catch (const std::exception& e) {
      ann.reset();
      tombstones.clear();
      training_error = e.what();
      retry_at = 2 * static_cast<std::size_t>(exact->size());
      if (!stage_file.empty()) {
        // The staging file could not be written (a full disk): built in memory instead.
        std::remove(stage_file.c_str());
        stage_file.clear();
        training_error = absl::StrCat(e.what(), "; built in memory instead");
        try {
          RebuildAnn(fitted);
          retry_at = 0;
        } catch (const std::exception& again) {
          ann.reset();
          training_error = again.what();
        }
      }
    }
    // The old structure, the training sample and the blocks are freed now: give their pages
    // back to the kernel (glibc keeps freed memory in its arenas otherwise, and a map
    // retrained or loaded at a million places left hundreds of MiB resident that no one used).
    malloc_trim(0);
  }

  void RebuildAnn(bool fitted) {
    ann.reset();
    DropStaged();
    tombstones.clear();
    const idx_t n = exact->size();
    if (settings.index_type == IndexType::kHnsw) {
      if (n == 0) return;
      auto* graph = new faiss::IndexHNSWFlat(dim, settings.hnsw_m, faiss::METRIC_INNER_PRODUCT);
      auto map = std::make_unique<faiss::IndexIDMap2>(graph);
      map->own_fields = true;
      std::vector<float> all(static_cast<std::size_t>(n) * dim);
      exact->ReconstructRange(0, n, all.data());
      map->add_with_ids(n, all.data(), exact->ids().data());
      ann = std::move(map);
      // Each vector, its level-0 links (2M) and upper levels (about 1 / M of the nodes, M
      // links each), and its id.
      ann_bytes_per_vector =
          static_cast<std::size_t>(dim) * 4 + 2 * settings.hnsw_m * 4 + 4 + 8 + 8 + 40;
      ann_fixed_bytes = 0;
      built_at = NowSeconds();
    } else if (IvfFamily(settings.index_type)) {
      if (static_cast<std::size_t>(n) < IvfMinPlaces()) return;  // exact until there is enough data
      const int d = settings.pca_dim > 0 ? settings.pca_dim : dim;
      // The training kept across a restart or made ahead (no k-means again), or a new one.
      const bool reuse = kept_training && static_cast<std::size_t>(n) < 4 * kept_trained_at;
      faiss::IndexIVFScalarQuantizer* ivf = nullptr;
      std::unique_ptr<faiss::Index> owned;
      if (reuse) {
        owned = std::move(kept_training);
        ivf = dynamic_cast<faiss::IndexIVFScalarQuantizer*>(
            settings.pca_dim > 0 ? dynamic_cast<faiss::IndexPreTransform*>(owned.get())->index
                                 : owned.get());
      } else {
        kept_training.reset();
        owned = NewIvfStructure(dim, settings, n, &ivf);
      }
      ivf->nprobe = std::max(settings.index_type == IndexType::kAuto ? AutoMinNprobe(dim) : 1,
                             settings.ivf_nprobe);
      if (!reuse) {
        const idx_t train_n = IvfTrainRows(n, ivf->nlist, dim);
        HalfRows sample(dim, train_n);
        std::vector<float> row(static_cast<std::size_t>(dim));
        for (idx_t i = 0; i < train_n; ++i) {
          exact->ReconstructRange(i * n / train_n, 1, row.data());
          sample.Append(row.data());
        }
        TrainIvfFromHalfRows(*owned, *ivf, sample);
      }
      // The place ids go into the inverted lists themselves (IVF takes ids natively). Not an
      // IndexIDMap2 around it: that maps positions to ids, and an IVF removal does not shift
      // the positions of the entries left, so after a delete the map named the wrong places.
      // Added in blocks, so that no second full copy of the descriptors is ever made.
      constexpr idx_t kBlock = 16384;
      std::vector<float> block(static_cast<std::size_t>(std::min(kBlock, n)) * dim);
      // A kept training's list of each place (UseListAssignments): no centroid search for
      // the places it names, which at a million places is most of a start's time.
      const bool assigned = reuse && settings.pca_dim == 0 && !kept_lists.empty();
      auto* pre =
          settings.pca_dim > 0 ? dynamic_cast<faiss::IndexPreTransform*>(owned.get()) : nullptr;
      // Beside a serving index, the entries go to the staging file: memory then holds the
      // serving index's codes and this one's list numbers only (8 bytes a place).
      std::FILE* stage = nullptr;
      if (fitted && !stage_file.empty() &&
          dynamic_cast<faiss::ArrayInvertedLists*>(ivf->invlists) != nullptr) {
        stage = std::fopen(stage_file.c_str(), "wb");  // on failure: built in memory
      }
      struct Closer {
        std::FILE*& f;
        ~Closer() {
          if (f) std::fclose(f);
        }
      } closer{stage};
      std::vector<idx_t> lists, all_lists;
      std::vector<uint8_t> codes;
      for (idx_t from = 0; from < n; from += kBlock) {
        const idx_t m = std::min(kBlock, n - from);
        exact->ReconstructRange(from, m, block.data());
        const idx_t* ids = exact->ids().data() + from;
        // What the IVF part sees: the rows after PCA, where there is one.
        const float* x = pre ? pre->apply_chain(m, block.data()) : block.data();
        std::unique_ptr<const float[]> transformed(x != block.data() ? x : nullptr);
        lists.assign(static_cast<std::size_t>(m), -1);
        std::vector<idx_t> missing;
        for (idx_t i = 0; i < m; ++i) {
          auto it = assigned ? std::lower_bound(kept_lists.begin(), kept_lists.end(),
                                                std::make_pair(ids[i], idx_t{-1}))
                             : kept_lists.end();
          if (it != kept_lists.end() && it->first == ids[i]) {
            lists[i] = it->second;
          } else {
            missing.push_back(i);
          }
        }
        if (static_cast<idx_t>(missing.size()) == m) {
          ivf->quantizer->assign(m, x, lists.data());
        } else if (!missing.empty()) {
          std::vector<float> rows(missing.size() * static_cast<std::size_t>(d));
          for (std::size_t k = 0; k < missing.size(); ++k)
            std::copy_n(x + missing[k] * d, d, rows.data() + k * d);
          std::vector<idx_t> got(missing.size());
          ivf->quantizer->assign(static_cast<idx_t>(missing.size()), rows.data(), got.data());
          for (std::size_t k = 0; k < missing.size(); ++k) lists[missing[k]] = got[k];
        }
        if (!stage) {
          ivf->add_core(m, x, ids, lists.data());
          continue;
        }
        // The same codes add_core makes (residuals to the list's centroid, 8-bit), each entry
        // written as its id then its code.
        const std::size_t cs = ivf->code_size;
        codes.resize(static_cast<std::size_t>(m) * cs);
        ivf->encode_vectors(m, x, lists.data(), codes.data(), /*include_listnos=*/false);
        for (idx_t i = 0; i < m; ++i) {
          if (std::fwrite(&ids[i], sizeof(idx_t), 1, stage) != 1 ||
              std::fwrite(codes.data() + i * cs, 1, cs, stage) != cs) {
            throw std::runtime_error(absl::StrCat(
                stage_file, ": cannot write the staged lists: ", std::strerror(errno)));
          }
        }
        all_lists.insert(all_lists.end(), lists.begin(), lists.end());
      }
      if (pre) pre->ntotal = ivf->ntotal;
      kept_lists.clear();
      kept_lists.shrink_to_fit();
      if (stage) {
        if (std::fclose(std::exchange(stage, nullptr)) != 0) {
          throw std::runtime_error(
              absl::StrCat(stage_file, ": cannot write the staged lists: ", std::strerror(errno)));
        }
        // Built, without its entries: MaterializeLocked reads them back.
        DropStaged();
        staged_file = stage_file;
        staged_ivf = ivf;
        staged = std::move(owned);
        staged_lists = std::move(all_lists);
      } else {
        // The lists grew by doubling while they were filled: after a bulk load, give back
        // what they do not use (up to half of the codes' memory).
        auto* array = fitted ? dynamic_cast<faiss::ArrayInvertedLists*>(ivf->invlists) : nullptr;
        if (array) {
          for (std::size_t l = 0; l < array->nlist; ++l) {
            array->codes[l].shrink_to_fit();
            array->ids[l].shrink_to_fit();
          }
        }
        ann = std::move(owned);
      }
      trained_at = reuse ? kept_trained_at : static_cast<std::size_t>(n);
      // The code and its id in the list.
      ann_bytes_per_vector = static_cast<std::size_t>(d) + 8;
      ann_fixed_bytes = static_cast<std::size_t>(ivf->nlist) * d * 4 +
                        (settings.pca_dim > 0 ? static_cast<std::size_t>(dim) * d * 4 : 0);
      built_at = reuse ? kept_built_at : NowSeconds();
    }
  }

  // A staged build (BeginBulkAdd beside_serving) becomes the index that answers: each list
  // sized exactly to its entries (no growth slack), then filled from the staging file in the
  // order a build in memory adds them, so the lists are the same. A failure builds the lists
  // in memory instead (RebuildAnnOrFallBack). Under the exclusive lock.
  void MaterializeLocked() {
    if (!staged) return;
    try {
      auto* array = dynamic_cast<faiss::ArrayInvertedLists*>(staged_ivf->invlists);
      const std::size_t cs = staged_ivf->code_size;
      const std::size_t n = staged_lists.size();
      std::vector<std::size_t> fill(array->nlist, 0);
      for (idx_t l : staged_lists) ++fill[static_cast<std::size_t>(l)];
      for (std::size_t l = 0; l < array->nlist; ++l) {
        std::vector<uint8_t>(fill[l] * cs).swap(array->codes[l]);
        std::vector<idx_t>(fill[l]).swap(array->ids[l]);
        fill[l] = 0;
      }
      std::FILE* f = std::fopen(staged_file.c_str(), "rb");
      if (!f) {
        throw std::runtime_error(
            absl::StrCat(staged_file, ": cannot read the staged lists: ", std::strerror(errno)));
      }
      std::unique_ptr<std::FILE, int (*)(std::FILE*)> closer(f, &std::fclose);
      const std::size_t record = sizeof(idx_t) + cs;
      constexpr std::size_t kChunk = 4096;
      std::vector<uint8_t> buf(kChunk * record);
      for (std::size_t at = 0; at < n; at += kChunk) {
        const std::size_t m = std::min(kChunk, n - at);
        if (std::fread(buf.data(), record, m, f) != m) {
          throw std::runtime_error(
              absl::StrCat(staged_file, ": the staged lists end early, at entry ", at));
        }
        for (std::size_t i = 0; i < m; ++i) {
          const std::size_t l = static_cast<std::size_t>(staged_lists[at + i]);
          const std::size_t slot = fill[l]++;
          std::memcpy(&array->ids[l][slot], buf.data() + i * record, sizeof(idx_t));
          std::memcpy(array->codes[l].data() + slot * cs, buf.data() + i * record + sizeof(idx_t),
                      cs);
        }
      }
      staged_ivf->ntotal = static_cast<idx_t>(n);
      staged->ntotal = static_cast<idx_t>(n);
      ann = std::move(staged);
      tombstones.clear();
      DropStaged();
    } catch (const std::exception& e) {
      DropStaged();
      training_error = absl::StrCat("the staged index could not be read back (", e.what(),
                                    "); built in memory instead");
      const std::string error = training_error;
      RebuildAnnOrFallBack(/*fitted=*/true);
      if (training_error.empty()) training_error = error;
    }
    malloc_trim(0);
  }
};

absl::StatusOr<std::unique_ptr<MapIndex>> MapIndex::Create(int dim, const MapSettings& settings,
                                                           const IndexStorage& storage) {
  if (dim < 1) return absl::InvalidArgumentError(absl::StrCat("index dim ", dim));
  if (settings.index_type == IndexType::kHnsw && (settings.hnsw_m < 4 || settings.hnsw_m > 256)) {
    return absl::InvalidArgumentError(
        absl::StrCat("settings.hnsw_m = ", settings.hnsw_m, "; expected 4..256"));
  }
  if (IvfFamily(settings.index_type)) {
    // Each setting on its own, with the value received.
    if (settings.ivf_nlist < 0 || settings.ivf_nlist > 65536) {
      return absl::InvalidArgumentError(absl::StrCat("settings.ivf_nlist = ", settings.ivf_nlist,
                                                     "; expected 0..65536 (0 = automatic)"));
    }
    if (settings.ivf_nprobe < 1 || settings.ivf_nprobe > 65536) {
      return absl::InvalidArgumentError(
          absl::StrCat("settings.ivf_nprobe = ", settings.ivf_nprobe, "; expected 1..65536"));
    }
    if (settings.pca_dim < 0 || settings.pca_dim > dim) {
      return absl::InvalidArgumentError(absl::StrCat("settings.pca_dim = ", settings.pca_dim,
                                                     "; expected 0..", dim, " (0 = off)"));
    }
  }
  auto impl = std::make_unique<Impl>();
  impl->dim = dim;
  impl->settings = settings;
  impl->storage = storage;
  impl->exact = std::make_unique<ExactCopy>(dim);
  return std::unique_ptr<MapIndex>(new MapIndex(std::move(impl)));
}

MapIndex::MapIndex(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
MapIndex::~MapIndex() {
  impl_.reset();
  malloc_trim(0);  // as after a rebuild: a swapped-out or deleted map's pages go back
}

absl::Status MapIndex::Add(const std::vector<uint64_t>& ids_in, const float* vectors_in,
                           const std::vector<IndexedMeta>& meta_in) {
  if (ids_in.empty()) return absl::OkStatus();
  const std::size_t dim = static_cast<std::size_t>(impl_->dim);
  std::unique_lock lock(impl_->mu);
  impl_->MaterializeLocked();
  // Ids already present are skipped: a replica applies its own writes and then meets them
  // again in the store's change feed.
  std::vector<uint64_t> kept_ids;
  std::vector<float> kept_vectors;
  std::vector<IndexedMeta> kept_meta;
  const bool any_present = std::any_of(ids_in.begin(), ids_in.end(),
                                       [&](uint64_t id) { return impl_->meta.count(id) > 0; });
  if (any_present) {
    std::unordered_set<uint64_t> seen;
    for (std::size_t i = 0; i < ids_in.size(); ++i) {
      if (impl_->meta.count(ids_in[i]) || !seen.insert(ids_in[i]).second) continue;
      kept_ids.push_back(ids_in[i]);
      kept_vectors.insert(kept_vectors.end(), vectors_in + i * dim, vectors_in + (i + 1) * dim);
      kept_meta.push_back(meta_in[i]);
    }
    if (kept_ids.empty()) return absl::OkStatus();
  }
  const std::vector<uint64_t>& ids = any_present ? kept_ids : ids_in;
  const float* vectors = any_present ? kept_vectors.data() : vectors_in;
  const std::vector<IndexedMeta>& meta = any_present ? kept_meta : meta_in;
  const std::size_t values = ids.size() * dim;
  for (std::size_t i = 0; i < values; ++i) {
    if (!std::isfinite(vectors[i])) {
      return absl::InvalidArgumentError(absl::StrCat(
          "descriptor of place ", ids[i / dim], " has a non-finite value; nothing was indexed"));
    }
  }
  std::vector<idx_t> fid(ids.begin(), ids.end());
  try {
    impl_->exact->Add(static_cast<idx_t>(ids.size()), vectors, fid.data());
    for (std::size_t i = 0; i < ids.size(); ++i) {
      IndexedMeta& m = impl_->meta[ids[i]];
      m = meta[i];
      impl_->meta_bytes += Impl::MetaBytes(m);
    }
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("index add failed: ", e.what()));
  }
  // The exact index holds the places now; the ANN structure is an accelerator whose failure
  // falls back to exact search instead of failing the add.
  const IndexType type = impl_->settings.index_type;
  impl_->MaybeMoveExactToFile();
  if (impl_->bulk) return absl::OkStatus();  // EndBulkAdd builds the ANN structure
  if (type == IndexType::kHnsw) {
    if (!impl_->ann) {
      impl_->RebuildAnnOrFallBack();
    } else {
      try {
        impl_->ann->add_with_ids(static_cast<idx_t>(ids.size()), vectors, fid.data());
      } catch (const std::exception&) {
        impl_->RebuildAnnOrFallBack();
      }
    }
  } else if (IvfFamily(type)) {
    const std::size_t n = static_cast<std::size_t>(impl_->exact->size());
    const bool due = !impl_->ann ? (n >= impl_->IvfMinPlaces() && n >= impl_->retry_at)
                                 : n >= 4 * impl_->trained_at;
    if (due) {
      impl_->RebuildAnnOrFallBack();
    } else if (impl_->ann) {
      try {
        AddToIvf(*impl_->ann, static_cast<idx_t>(ids.size()), vectors, fid.data());
      } catch (const std::exception&) {
        impl_->RebuildAnnOrFallBack();
      }
    }
  }
  return absl::OkStatus();
}

void MapIndex::BeginBulkAdd(std::size_t expected, bool beside_serving) {
  std::unique_lock lock(impl_->mu);
  impl_->MaterializeLocked();
  impl_->bulk = true;
  impl_->MaybeMoveExactToFile(expected);
  impl_->stage_file.clear();
  if (beside_serving && IvfFamily(impl_->settings.index_type) &&
      !impl_->storage.exact_file.empty()) {
    impl_->stage_file = impl_->storage.exact_file + ".staged";
  }
}

void MapIndex::Materialize() {
  std::unique_lock lock(impl_->mu);
  impl_->MaterializeLocked();
}

bool MapIndex::staged() const {
  std::shared_lock lock(impl_->mu);
  return impl_->staged != nullptr;
}

void MapIndex::EndBulkAdd() {
  std::unique_lock lock(impl_->mu);
  if (!impl_->bulk) return;
  impl_->bulk = false;
  const std::size_t n = static_cast<std::size_t>(impl_->exact->size());
  const IndexType type = impl_->settings.index_type;
  if (type == IndexType::kHnsw) {
    if (n > 0) impl_->RebuildAnnOrFallBack();
  } else if (IvfFamily(type)) {
    const bool due = !impl_->ann ? (n >= impl_->IvfMinPlaces() && n >= impl_->retry_at)
                                 : n >= 4 * impl_->trained_at;
    if (due) impl_->RebuildAnnOrFallBack(/*fitted=*/true);
  }
  impl_->stage_file.clear();
}

bool MapIndex::exact_in_file() const {
  std::shared_lock lock(impl_->mu);
  return impl_->exact->on_disk();
}

std::size_t MapIndex::Remove(const std::vector<uint64_t>& ids) {
  std::unique_lock lock(impl_->mu);
  impl_->MaterializeLocked();
  std::vector<idx_t> fid;
  for (uint64_t id : ids) {
    auto it = impl_->meta.find(id);
    if (it == impl_->meta.end()) continue;
    impl_->meta_bytes -= Impl::MetaBytes(it->second);
    impl_->meta.erase(it);
    fid.push_back(static_cast<idx_t>(id));
  }
  if (fid.empty()) return 0;
  faiss::IDSelectorBatch sel(fid.size(), fid.data());
  const std::size_t removed = impl_->exact->Remove(fid);
  if (impl_->ann) {
    if (impl_->settings.index_type == IndexType::kHnsw) {
      // HNSW graphs cannot drop nodes: tombstone them, rebuild when a quarter is dead.
      for (idx_t id : fid) impl_->tombstones.insert(static_cast<uint64_t>(id));
      if (impl_->tombstones.size() * 4 > static_cast<std::size_t>(impl_->ann->ntotal)) {
        impl_->RebuildAnnOrFallBack();
      }
    } else {
      impl_->ann->remove_ids(sel);
    }
  }
  return removed;
}

namespace {

// A filter as FAISS sees it while it scans the flat index inside the exact IndexIDMap2 (whose
// own search takes no parameters in FAISS 1.7.3): positions translated to place ids.
struct FilterSelector : faiss::IDSelector {
  const std::vector<idx_t>* id_map = nullptr;
  std::function<bool(uint64_t)> passes;
  bool is_member(idx_t i) const override {
    return i >= 0 && static_cast<std::size_t>(i) < id_map->size() &&
           passes(static_cast<uint64_t>((*id_map)[i]));
  }
};

}  // namespace

absl::StatusOr<std::vector<std::pair<uint64_t, float>>> MapIndex::Search(
    const float* query, int k, const QueryFilter& filter) const {
  std::shared_lock lock(impl_->mu);
  while (impl_->staged) {
    // The first query after a staged build reads the lists back (once; the others wait).
    lock.unlock();
    {
      std::unique_lock exclusive(impl_->mu);
      impl_->MaterializeLocked();
    }
    lock.lock();
  }
  std::vector<std::pair<uint64_t, float>> out;
  const idx_t total = impl_->exact->size();
  if (k <= 0 || total == 0) return out;
  // `rerank`: the candidates' scores are approximate (IVF's 8-bit codes); each passing one is
  // scored again from the exact copy's floats and the best k kept, so the order returned is
  // the exact order of the candidates.
  auto run = [&](faiss::Index* index, idx_t fetch, bool rerank = false) {
    std::vector<float> dist(fetch);
    std::vector<idx_t> labels(fetch);
    // IVF tests the filter during its scan: the fetch best are the fetch best that pass.
    std::function<bool(int64_t)> keep;
    if (!Unfiltered(filter)) {
      keep = [&](int64_t id) { return impl_->Passes(static_cast<uint64_t>(id), filter); };
    }
    if (!ScanIvf(*index, query, fetch, keep, dist.data(), labels.data())) {
      index->search(1, query, fetch, dist.data(), labels.data());  // HNSW
    }
    out.clear();
    std::vector<float> v(static_cast<std::size_t>(impl_->dim));
    for (idx_t i = 0; i < fetch && (rerank || static_cast<int>(out.size()) < k); ++i) {
      if (labels[i] < 0) continue;
      const uint64_t id = static_cast<uint64_t>(labels[i]);
      if (!impl_->Passes(id, filter)) continue;
      float score = dist[i];
      if (rerank) {
        impl_->exact->Reconstruct(labels[i], v.data());
        score = DotFloats(query, v.data(), static_cast<int>(v.size()));
      }
      out.emplace_back(id, score);
    }
    if (rerank) {
      std::stable_sort(out.begin(), out.end(),
                       [](const auto& a, const auto& b) { return a.second > b.second; });
      if (static_cast<int>(out.size()) > k) out.resize(static_cast<std::size_t>(k));
    }
  };
  // Exact search of the places that pass the filter, tested during one scan: a filter that
  // rejects the nearest places (a loop-closure query skipping the last frames, whose nearest
  // neighbours are all recent) costs one scan, where over-fetching doubled up to a full sort
  // of the map (487 ms median at 100 k places, hitpr-server-bench search --descriptors).
  auto exact_search = [&]() {
    const std::vector<idx_t>& ids = impl_->exact->ids();
    FilterSelector sel;
    sel.id_map = &ids;
    sel.passes = [&](uint64_t id) { return impl_->Passes(id, filter); };
    const idx_t fetch = std::min<idx_t>(k, total);
    std::vector<float> dist(fetch);
    std::vector<idx_t> pos(fetch);
    impl_->exact->Search(query, fetch, Unfiltered(filter) ? nullptr : &sel, dist.data(),
                         pos.data());
    out.clear();
    for (idx_t i = 0; i < fetch; ++i) {
      if (pos[i] >= 0 && static_cast<std::size_t>(pos[i]) < ids.size()) {
        out.emplace_back(static_cast<uint64_t>(ids[pos[i]]), dist[i]);
      }
    }
  };
  try {
    if (!impl_->ann) {
      exact_search();
      return out;
    }
    // ANN: 4k + 16 candidates. IVF tests the filter in its scan (ScanIvf); HNSW over-fetches
    // for filters, doubling to at most 4,096. What the candidates cannot fill comes from the
    // exact index.
    faiss::Index* ann = impl_->ann.get();
    // Codes after PCA rank more coarsely: more candidates are re-ranked (preads of the exact
    // copy, or lookups in memory).
    const idx_t first = impl_->settings.pca_dim > 0
                            ? std::max<idx_t>(4 * static_cast<idx_t>(k) + 16, kPcaRerank)
                            : 4 * static_cast<idx_t>(k) + 16;
    idx_t fetch = std::min<idx_t>(total + static_cast<idx_t>(impl_->tombstones.size()), first);
    const idx_t limit = std::min<idx_t>(ann->ntotal, 4096);
    const bool rerank = impl_->settings.index_type != IndexType::kHnsw;  // HNSW scores are exact
    for (;;) {
      run(ann, std::min(fetch, std::max<idx_t>(1, ann->ntotal)), rerank);
      if (static_cast<int>(out.size()) >= k || fetch >= limit) break;
      fetch = std::min(fetch * 2, limit);
    }
    if (static_cast<int>(out.size()) < k) exact_search();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("index search failed: ", e.what()));
  }
  return out;
}

std::size_t MapIndex::size() const {
  std::shared_lock lock(impl_->mu);
  return static_cast<std::size_t>(impl_->exact->size());
}
int MapIndex::dim() const { return impl_->dim; }
IndexType MapIndex::type() const { return impl_->settings.index_type; }
std::string MapIndex::search_kind() const {
  std::shared_lock lock(impl_->mu);
  if (!impl_->ann) return "exact";
  return impl_->settings.index_type == IndexType::kHnsw ? "hnsw" : "ivf";
}
std::size_t MapIndex::memory_bytes() const {
  std::shared_lock lock(impl_->mu);
  // The exact copy (floats, or only the id maps of a file), the filter metadata, the ANN
  // structure.
  std::size_t bytes = impl_->exact->memory_bytes() + impl_->meta_bytes;
  bytes += impl_->tombstones.size() * 32;
  if (!impl_->ann) return bytes;
  // IVF lists: what they hold room for (their growth slack too), not only their entries.
  auto* pre = dynamic_cast<const faiss::IndexPreTransform*>(impl_->ann.get());
  auto* ivf = dynamic_cast<const faiss::IndexIVF*>(pre ? pre->index : impl_->ann.get());
  auto* array = ivf ? dynamic_cast<const faiss::ArrayInvertedLists*>(ivf->invlists) : nullptr;
  if (array) {
    for (std::size_t l = 0; l < array->nlist; ++l)
      bytes += array->ids[l].capacity() * sizeof(idx_t) + array->codes[l].capacity();
    return bytes + impl_->ann_fixed_bytes;
  }
  return bytes + static_cast<std::size_t>(impl_->ann->ntotal) * impl_->ann_bytes_per_vector +
         impl_->ann_fixed_bytes;
}

double MapIndex::trained_at() const {
  std::shared_lock lock(impl_->mu);
  return impl_->ann ? impl_->built_at : 0;
}

bool MapIndex::trained_ann() const {
  std::shared_lock lock(impl_->mu);
  return impl_->ann != nullptr;
}

std::string MapIndex::TakeTrainingError() {
  std::unique_lock lock(impl_->mu);
  return std::exchange(impl_->training_error, std::string());
}

std::string MapIndex::TrainingBytes() const {
  // Exclusive: the index is written with empty lists in place of its own for a moment (a copy
  // of the index without them costs nothing; a clone copied every code first, 1.6 GB at a
  // million places).
  std::unique_lock lock(impl_->mu);
  if (!impl_->ann || !IvfFamily(impl_->settings.index_type)) return "";
  faiss::Index* outer = impl_->ann.get();
  auto* pre = dynamic_cast<faiss::IndexPreTransform*>(outer);
  auto* ivf = dynamic_cast<faiss::IndexIVF*>(pre ? pre->index : outer);
  if (!ivf) return "";
  faiss::ArrayInvertedLists empty_lists(ivf->nlist, ivf->code_size);
  struct Swap {
    faiss::IndexIVF* ivf;
    faiss::IndexPreTransform* pre;
    faiss::InvertedLists* lists;
    idx_t ntotal;
    ~Swap() {
      ivf->invlists = lists;
      ivf->ntotal = ntotal;
      if (pre) pre->ntotal = ntotal;
    }
  } swap{ivf, pre, ivf->invlists, ivf->ntotal};
  ivf->invlists = &empty_lists;  // the centroids and quantiser ranges stay; the lists go
  ivf->ntotal = 0;
  if (pre) pre->ntotal = 0;
  return SerializeTraining(outer, impl_->dim, impl_->settings.pca_dim, impl_->trained_at,
                           impl_->built_at);
}

absl::Status MapIndex::UseTraining(const std::string& bytes) {
  TrainingHeader h{};
  if (bytes.size() <= sizeof(h)) {
    return absl::InvalidArgumentError(absl::StrCat("index training: ", bytes.size(), " bytes"));
  }
  std::memcpy(&h, bytes.data(), sizeof(h));
  if (std::memcmp(h.magic, kTrainingMagic, 4) != 0) {
    return absl::InvalidArgumentError("index training: not an HPT1 training");
  }
  if (!IvfFamily(impl_->settings.index_type) || h.dim != static_cast<uint32_t>(impl_->dim) ||
      h.pca_dim != static_cast<uint32_t>(impl_->settings.pca_dim) || h.trained_at == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("index training: made for ", h.dim, "-d descriptors, PCA ", h.pca_dim,
                     "; this index is ", IndexTypeName(impl_->settings.index_type), " of ",
                     impl_->dim, "-d, PCA ", impl_->settings.pca_dim));
  }
  std::unique_ptr<faiss::Index> index;
  try {
    faiss::VectorIOReader r;
    r.data.assign(bytes.begin() + sizeof(h), bytes.end());
    index.reset(faiss::read_index(&r));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("index training: ", e.what()));
  }
  faiss::Index* inner = index.get();
  if (impl_->settings.pca_dim > 0) {
    auto* pre = dynamic_cast<faiss::IndexPreTransform*>(inner);
    inner = pre ? pre->index : nullptr;
  }
  auto* ivf = dynamic_cast<faiss::IndexIVFScalarQuantizer*>(inner);
  if (!ivf || !index->is_trained || index->d != impl_->dim || index->ntotal != 0 ||
      ivf->metric_type != faiss::METRIC_INNER_PRODUCT) {
    return absl::InvalidArgumentError(
        "index training: not an empty, trained inner-product IVF index of this size");
  }
  std::unique_lock lock(impl_->mu);
  impl_->kept_training = std::move(index);
  impl_->kept_trained_at = h.trained_at;
  impl_->kept_built_at = h.built_at;
  return absl::OkStatus();
}

std::string MapIndex::ListAssignmentBytes() const {
  std::shared_lock lock(impl_->mu);
  if (!impl_->ann || !IvfFamily(impl_->settings.index_type) || impl_->settings.pca_dim > 0)
    return "";
  const auto* ivf = dynamic_cast<const faiss::IndexIVF*>(impl_->ann.get());
  if (!ivf) return "";
  std::vector<std::pair<uint64_t, uint32_t>> pairs;
  pairs.reserve(static_cast<std::size_t>(ivf->ntotal));
  for (std::size_t l = 0; l < ivf->nlist; ++l) {
    const std::size_t size = ivf->invlists->list_size(l);
    faiss::InvertedLists::ScopedIds ids(ivf->invlists, l);
    for (std::size_t k = 0; k < size; ++k)
      pairs.emplace_back(static_cast<uint64_t>(ids[k]), static_cast<uint32_t>(l));
  }
  std::sort(pairs.begin(), pairs.end());
  return SerializeLists(pairs, impl_->trained_at, impl_->built_at);
}

absl::Status MapIndex::UseListAssignments(const std::string& bytes) {
  ListsHeader h{};
  if (bytes.size() < sizeof(h)) {
    return absl::InvalidArgumentError(absl::StrCat("list assignments: ", bytes.size(), " bytes"));
  }
  std::memcpy(&h, bytes.data(), sizeof(h));
  if (std::memcmp(h.magic, kListsMagic, 4) != 0 || bytes.size() != sizeof(h) + 12 * h.count) {
    return absl::InvalidArgumentError("list assignments: not an HPL1 file of its stated size");
  }
  std::unique_lock lock(impl_->mu);
  const auto* ivf = impl_->kept_training
                        ? dynamic_cast<const faiss::IndexIVF*>(impl_->kept_training.get())
                        : nullptr;
  if (!ivf || h.trained_at != impl_->kept_trained_at || h.built_at != impl_->kept_built_at) {
    return absl::InvalidArgumentError(
        "list assignments: not of the kept training (UseTraining first, with the training they "
        "were made under)");
  }
  std::vector<std::pair<idx_t, idx_t>> lists(static_cast<std::size_t>(h.count));
  const char* at = bytes.data() + sizeof(h);
  for (auto& [id, list] : lists) {
    uint64_t i;
    uint32_t l;
    std::memcpy(&i, at, 8);
    std::memcpy(&l, at + 8, 4);
    at += 12;
    if (l >= ivf->nlist) {
      return absl::InvalidArgumentError(
          absl::StrCat("list assignments: list ", l, " of an index of ", ivf->nlist));
    }
    id = static_cast<idx_t>(i);
    list = static_cast<idx_t>(l);
  }
  if (!std::is_sorted(lists.begin(), lists.end())) {
    return absl::InvalidArgumentError("list assignments: not sorted by id");
  }
  impl_->kept_lists = std::move(lists);
  return absl::OkStatus();
}

absl::StatusOr<MapIndex::Prepared> MapIndex::Prepare(int dim, const MapSettings& settings,
                                                     std::size_t n, const RowScan& scan) {
  Prepared out;
  if (!IvfFamily(settings.index_type) || n < IvfMinPlacesFor(settings)) return out;
  const idx_t rows = static_cast<idx_t>(n);
  try {
    faiss::IndexIVFScalarQuantizer* ivf = nullptr;
    std::unique_ptr<faiss::Index> owned = NewIvfStructure(dim, settings, rows, &ivf);
    ivf->nprobe = std::max(settings.index_type == IndexType::kAuto ? AutoMinNprobe(dim) : 1,
                           settings.ivf_nprobe);
    {
      // The rows a build samples (IvfTrainRows): row i * n / train_n.
      const idx_t train_n = IvfTrainRows(rows, ivf->nlist, dim);
      HalfRows sample(dim, train_n);
      idx_t seen = 0;
      if (absl::Status s = scan([&](uint64_t, const float* row) {
            if (sample.size() < train_n && seen == sample.size() * rows / train_n) {
              sample.Append(row);
            }
            ++seen;
          });
          !s.ok()) {
        return s;
      }
      // Rows added since n was counted come after the sampled ones; where rows went (places
      // deleted meanwhile), the training is made on those sampled, if enough are left.
      if (sample.size() < static_cast<idx_t>(ivf->nlist)) {
        return absl::FailedPreconditionError(
            absl::StrCat("the rows went while the index training was made: ", seen, " read, ", n,
                         " expected, too few for ", ivf->nlist, " lists"));
      }
      TrainIvfFromHalfRows(*owned, *ivf, sample);
    }
    const double built_at = NowSeconds();
    out.training = SerializeTraining(owned.get(), dim, settings.pca_dim, n, built_at);
    if (out.training.empty()) {
      return absl::InternalError("the index training made ahead could not be written");
    }
    if (settings.pca_dim > 0) return out;  // lists are kept without PCA only
    // Each row's list: the centroid search a build would make, a block at a time.
    constexpr std::size_t kBlock = 16384;
    std::vector<std::pair<uint64_t, uint32_t>> pairs;
    pairs.reserve(n);
    const std::size_t block_rows = std::min(kBlock, n);
    std::vector<float> block(block_rows * static_cast<std::size_t>(dim));
    std::vector<uint64_t> ids;
    std::vector<idx_t> lists;
    auto flush = [&] {
      const idx_t m = static_cast<idx_t>(ids.size());
      lists.resize(ids.size());
      if (m > 0) ivf->quantizer->assign(m, block.data(), lists.data());
      for (std::size_t i = 0; i < ids.size(); ++i)
        pairs.emplace_back(ids[i], static_cast<uint32_t>(lists[i]));
      ids.clear();
    };
    if (absl::Status s = scan([&](uint64_t id, const float* row) {
          std::copy_n(row, dim, block.data() + ids.size() * dim);
          ids.push_back(id);
          if (ids.size() == block_rows) flush();
        });
        !s.ok()) {
      return s;
    }
    flush();
    std::sort(pairs.begin(), pairs.end());
    out.lists = SerializeLists(pairs, n, built_at);
    return out;
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("making the index training ahead: ", e.what()));
  }
}

std::vector<uint64_t> MapIndex::Ids() const {
  std::shared_lock lock(impl_->mu);
  const std::vector<idx_t>& all = impl_->exact->ids();
  std::vector<uint64_t> ids(all.begin(), all.end());
  std::sort(ids.begin(), ids.end());
  return ids;
}

}  // namespace hitpr::server
