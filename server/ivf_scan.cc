#include "server/ivf_scan.h"

#include <faiss/Clustering.h>
#include <faiss/IndexFlat.h>
#include <faiss/IndexIVF.h>
#include <faiss/IndexPreTransform.h>
#include <faiss/IndexScalarQuantizer.h>
#include <faiss/impl/FaissAssert.h>
#include <faiss/utils/fp16.h>
#include <faiss/utils/random.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <stdexcept>
#include <utility>
#include <vector>

namespace hitpr::server {

// Built with -fopenmp-simd (server/CMakeLists.txt): the reductions vectorise, in the order the
// pragma allows, for each target the loader may pick.
__attribute__((target_clones("avx512f", "avx2", "default"))) float DotFloats(const float* a,
                                                                             const float* b,
                                                                             int n) {
  float s = 0;
#pragma omp simd reduction(+ : s)
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

__attribute__((target_clones("avx512f", "avx2", "default"))) float DotBytes(const float* a,
                                                                            const uint8_t* b,
                                                                            int n) {
  float s = 0;
#pragma omp simd reduction(+ : s)
  for (int i = 0; i < n; ++i) s += a[i] * static_cast<float>(b[i]);
  return s;
}

namespace {

using idx_t = faiss::Index::idx_t;

// The IVF index under any pre-transforms, or null when it is not one this file scans.
const faiss::IndexIVFScalarQuantizer* ScannableIvf(const faiss::Index& index) {
  const faiss::Index* inner = &index;
  if (const auto* pre = dynamic_cast<const faiss::IndexPreTransform*>(inner)) inner = pre->index;
  const auto* ivf = dynamic_cast<const faiss::IndexIVFScalarQuantizer*>(inner);
  if (!ivf || ivf->metric_type != faiss::METRIC_INNER_PRODUCT ||
      ivf->sq.qtype != faiss::ScalarQuantizer::QT_8bit ||
      ivf->sq.trained.size() != 2 * static_cast<std::size_t>(ivf->d) ||
      ivf->code_size != static_cast<std::size_t>(ivf->d) || !ivf->is_trained) {
    return nullptr;
  }
  return ivf;
}

// Best-first order of (score, label); a min-heap keeps the k best seen.
bool Better(const std::pair<float, idx_t>& a, const std::pair<float, idx_t>& b) {
  return a.first > b.first || (a.first == b.first && a.second < b.second);
}

}  // namespace

bool CanScanIvf(const faiss::Index& index) { return ScannableIvf(index) != nullptr; }

bool ScanIvf(const faiss::Index& index, const float* query, int64_t k,
             const std::function<bool(int64_t)>& keep, float* dist, int64_t* labels, int nprobe) {
  const faiss::IndexIVFScalarQuantizer* ivf = ScannableIvf(index);
  for (int64_t i = 0; i < k; ++i) {
    dist[i] = -std::numeric_limits<float>::infinity();
    labels[i] = -1;
  }
  if (!ivf) return false;
  if (k <= 0) return true;
  // The query in the IVF's space (PCA and the like applied).
  std::unique_ptr<const float[]> transformed;
  const float* q = query;
  if (const auto* pre = dynamic_cast<const faiss::IndexPreTransform*>(&index)) {
    const float* x = pre->apply_chain(1, query);
    if (x != query) transformed.reset(x);
    q = x;
  }
  const int d = static_cast<int>(ivf->d);
  const idx_t nlist = static_cast<idx_t>(ivf->nlist);
  const idx_t probe = std::min<idx_t>(nprobe > 0 ? nprobe : static_cast<idx_t>(ivf->nprobe), nlist);

  // Coarse: the probe best centroids by inner product.
  std::vector<std::pair<float, idx_t>> lists;
  if (const auto* flat = dynamic_cast<const faiss::IndexFlat*>(ivf->quantizer);
      flat && flat->metric_type == faiss::METRIC_INNER_PRODUCT && flat->ntotal == nlist) {
    const float* c = flat->get_xb();
    lists.resize(static_cast<std::size_t>(nlist));
    for (idx_t l = 0; l < nlist; ++l) lists[l] = {DotFloats(q, c + l * d, d), l};
    std::partial_sort(lists.begin(), lists.begin() + probe, lists.end(), Better);
    lists.resize(static_cast<std::size_t>(probe));
  } else {
    std::vector<float> cd(static_cast<std::size_t>(probe));
    std::vector<idx_t> cl(static_cast<std::size_t>(probe));
    ivf->quantizer->search(1, q, probe, cd.data(), cl.data());
    for (idx_t i = 0; i < probe; ++i) {
      if (cl[i] >= 0) lists.emplace_back(cd[i], cl[i]);
    }
  }

  // A code c decodes to vmin + (c + 0.5) / 255 * vdiff per component (FAISS's 8-bit
  // non-uniform quantiser), so <q, decoded> = <q, vmin + vdiff / 510> + <q * vdiff / 255, c>.
  const float* vmin = ivf->sq.trained.data();
  const float* vdiff = vmin + d;
  std::vector<float> scaled(static_cast<std::size_t>(d));
  double offset = 0;
  for (int i = 0; i < d; ++i) {
    scaled[i] = q[i] * vdiff[i] / 255.0f;
    offset += static_cast<double>(q[i]) * (vmin[i] + 0.5f * vdiff[i] / 255.0f);
  }

  std::vector<std::pair<float, idx_t>> heap;  // min-heap under Better: the worst kept on top
  heap.reserve(static_cast<std::size_t>(k) + 1);
  for (const auto& [coarse, l] : lists) {
    const std::size_t size = ivf->invlists->list_size(static_cast<std::size_t>(l));
    if (size == 0) continue;
    faiss::InvertedLists::ScopedCodes codes(ivf->invlists, static_cast<std::size_t>(l));
    faiss::InvertedLists::ScopedIds ids(ivf->invlists, static_cast<std::size_t>(l));
    const float base = static_cast<float>(offset) + (ivf->by_residual ? coarse : 0.0f);
    for (std::size_t j = 0; j < size; ++j) {
      const idx_t id = ids[j];
      if (keep && !keep(id)) continue;
      const float s = base + DotBytes(scaled.data(), codes.get() + j * d, d);
      if (static_cast<int64_t>(heap.size()) < k) {
        heap.emplace_back(s, id);
        std::push_heap(heap.begin(), heap.end(), Better);
      } else if (Better({s, id}, heap.front())) {
        std::pop_heap(heap.begin(), heap.end(), Better);
        heap.back() = {s, id};
        std::push_heap(heap.begin(), heap.end(), Better);
      }
    }
  }
  std::sort(heap.begin(), heap.end(), Better);
  for (std::size_t i = 0; i < heap.size(); ++i) {
    dist[i] = heap[i].first;
    labels[i] = heap[i].second;
  }
  return true;
}

namespace {

// The 8-bit quantiser's ranges (TrainIvfFromHalfRows) over rows that `fetch` writes as floats
// (row index, destination).
void TrainResidualRows(faiss::IndexIVFScalarQuantizer& ivf, int64_t n,
                       const std::function<void(int64_t, float*)>& fetch) {
  faiss::ScalarQuantizer& sq = ivf.sq;
  const int d = ivf.d;
  // The rows FAISS trains on: all of them, or the first 100,000 of a permutation with seed 1234
  // (fvecs_maybe_subsample).
  constexpr int64_t kMaxRows = 100000;
  const int64_t rows = std::min(n, kMaxRows);
  std::vector<int> perm;
  if (n > kMaxRows) {
    perm.resize(static_cast<std::size_t>(n));
    faiss::rand_perm(perm.data(), static_cast<std::size_t>(n), 1234);
  }
  std::vector<float> lo(static_cast<std::size_t>(d), HUGE_VALF);
  std::vector<float> hi(static_cast<std::size_t>(d), -HUGE_VALF);
  constexpr int64_t kBlock = 8192;
  const std::size_t block = static_cast<std::size_t>(std::min(kBlock, rows));
  std::vector<float> in(block * d), residuals(block * d);
  std::vector<faiss::Index::idx_t> lists(block);
  for (int64_t from = 0; from < rows; from += kBlock) {
    const int64_t m = std::min(kBlock, rows - from);
    for (int64_t i = 0; i < m; ++i) {
      fetch(perm.empty() ? from + i : static_cast<int64_t>(perm[from + i]), in.data() + i * d);
    }
    ivf.quantizer->assign(m, in.data(), lists.data());
    ivf.quantizer->compute_residual_n(m, in.data(), residuals.data(), lists.data());
    for (int64_t i = 0; i < m; ++i) {
      const float* r = residuals.data() + i * d;
      for (int j = 0; j < d; ++j) {
        lo[j] = std::min(lo[j], r[j]);
        hi[j] = std::max(hi[j], r[j]);
      }
    }
  }
  // FAISS's layout of an 8-bit per-dimension range: the d minima, then the d ranges.
  sq.trained.resize(2 * static_cast<std::size_t>(d));
  for (int j = 0; j < d; ++j) {
    sq.trained[j] = lo[j];
    sq.trained[d + j] = hi[j] - lo[j];
  }
}

bool ResidualByBlocks(const faiss::IndexIVFScalarQuantizer& ivf) {
  const faiss::ScalarQuantizer& sq = ivf.sq;
  return sq.qtype == faiss::ScalarQuantizer::QT_8bit &&
         sq.rangestat == faiss::ScalarQuantizer::RS_minmax && sq.rangestat_arg == 0 &&
         ivf.by_residual;
}

// `values` 16-bit codes to floats, times 2^exponent.
void DecodeHalves(const uint8_t* bytes, std::size_t values, int exponent, float* x) {
  const float scale = std::ldexp(1.0f, exponent);
  for (std::size_t i = 0; i < values; ++i) {
    uint16_t h;
    std::memcpy(&h, bytes + 2 * i, 2);
    x[i] = faiss::decode_fp16(h) * scale;
  }
}

// A codec for faiss::Clustering::train_encoded: HalfRows' codes to floats, scaled back.
struct HalfCodec : faiss::Index {
  HalfCodec(int dim, int exponent_) : faiss::Index(dim), exponent(exponent_) {}
  int exponent;
  std::size_t sa_code_size() const override { return static_cast<std::size_t>(d) * 2; }
  void sa_decode(idx_t n, const uint8_t* bytes, float* x) const override {
    DecodeHalves(bytes, static_cast<std::size_t>(n) * d, exponent, x);
  }
  void add(idx_t, const float*) override { FAISS_THROW_MSG("HalfCodec only decodes"); }
  void search(idx_t, const float*, idx_t, float*, idx_t*,
              const faiss::SearchParameters*) const override {
    FAISS_THROW_MSG("HalfCodec only decodes");
  }
  void reset() override {}
};

}  // namespace

HalfRows::HalfRows(int d, int64_t capacity) : d_(d), capacity_(capacity) {
  codes_.resize(static_cast<std::size_t>(capacity) * d);
}

void HalfRows::Append(const float* row) {
  if (n_ >= capacity_) throw std::length_error("HalfRows: more rows than its capacity");
  float top = 0;
  for (int j = 0; j < d_; ++j) {
    // As FAISS's k-means refuses a float sample with them (its codec path does not look).
    if (!std::isfinite(row[j])) throw std::invalid_argument("input contains NaN's or Inf's");
    top = std::max(top, std::fabs(row[j]));
  }
  if (!scaled_ && top > 0) {
    // The first row with a non-zero value puts its largest magnitude in [0.5, 1).
    std::frexp(top, &exponent_);
    scaled_ = true;
  }
  // Kept at most 2^15 after scaling (fp16 reaches 65,504): a larger value raises the exponent,
  // and the rows held are re-encoded at it.
  if (top > std::ldexp(32768.0f, exponent_)) {
    int e = 0;
    std::frexp(top, &e);  // top < 2^e
    const int raised = e - 15;
    const float down = std::ldexp(1.0f, exponent_ - raised);
    const std::size_t held = static_cast<std::size_t>(n_) * d_;
    for (std::size_t i = 0; i < held; ++i) {
      codes_[i] = faiss::encode_fp16(faiss::decode_fp16(codes_[i]) * down);
    }
    exponent_ = raised;
  }
  const float inv = std::ldexp(1.0f, -exponent_);
  uint16_t* out = codes_.data() + static_cast<std::size_t>(n_) * d_;
  for (int j = 0; j < d_; ++j) out[j] = faiss::encode_fp16(row[j] * inv);
  ++n_;
}

void HalfRows::Decode(int64_t first, int64_t n, float* out) const {
  DecodeHalves(reinterpret_cast<const uint8_t*>(codes_.data() + first * d_),
               static_cast<std::size_t>(n) * d_, exponent_, out);
}

void TrainIvfFromHalfRows(faiss::Index& owned, faiss::IndexIVFScalarQuantizer& ivf,
                          const HalfRows& sample) {
  const int64_t n = sample.size();
  if (&owned != &ivf || !ResidualByBlocks(ivf)) {
    std::vector<float> x(static_cast<std::size_t>(n) * sample.d());
    sample.Decode(0, n, x.data());
    owned.train(n, x.data());
    return;
  }
  const HalfCodec codec(sample.d(), sample.exponent());
  // Level1Quantizer::train_q1 for a quantiser that does not train alone, its k-means fed a
  // block of FAISS's own search size (4,096 queries) at a time, so its searches are the ones a
  // float sample gets.
  faiss::ClusteringParameters cp = ivf.cp;
  cp.decode_block_size = 4096;
  faiss::Clustering clustering(ivf.d, static_cast<int>(ivf.nlist), cp);
  ivf.quantizer->reset();
  clustering.train_encoded(n, reinterpret_cast<const uint8_t*>(sample.codes()), &codec,
                           *ivf.quantizer);
  ivf.quantizer->is_trained = true;
  TrainResidualRows(ivf, n, [&](int64_t row, float* out) { sample.Decode(row, 1, out); });
  ivf.is_trained = true;
}

}  // namespace hitpr::server
