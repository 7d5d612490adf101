#pragma once

// The search of an IVF map's 8-bit codes (faiss::IndexIVFScalarQuantizer, QT_8bit, inner
// product, by residual or not, optionally after a faiss::IndexPreTransform such as PCA),
// computed here rather than by FAISS's own scanner. The Debian build of FAISS is compiled for
// the x86-64 baseline, so its code scan decodes one component at a time, and its coarse search
// scores the centroids one float at a time: at a million places of the 1,624-d descriptor
// (4,000 lists, 16 probed) they took 9-12 ms of a query. Here both are dot products compiled
// for the CPU at hand (AVX-512, AVX2 or the baseline, chosen when the program loads), the
// codes' affine decoding folded into the query once per search (docs/benchmarks.md,
// "Scale"). The scores are FAISS's up to float rounding; the candidates are the ones FAISS
// would return, as tests/server/ivf_scan_test.cc checks against FAISS's own search.
//
// Internal to server/ (FAISS types; index.cc uses it).

#include <cstdint>
#include <functional>
#include <vector>

namespace faiss {
struct Index;
struct IndexIVFScalarQuantizer;
}  // namespace faiss

namespace hitpr::server {

// Inner product of n floats, and of n floats with n bytes (each byte taken as its value).
float DotFloats(const float* a, const float* b, int n);
float DotBytes(const float* a, const uint8_t* b, int n);

// Whether ScanIvf can search `index` (the kinds above); otherwise use index.search.
bool CanScanIvf(const faiss::Index& index);

// What index.search(1, query, k, ...) returns, with `keep` (may be empty) applied to each
// code's id during the scan, so that the k best are the k best that pass: `dist` and `labels`
// hold k entries, best first, padded with -1 labels when fewer candidates (that pass) are in
// the probed lists. `nprobe` 0: the index's own. False (and nothing found) when `index` is not
// one CanScanIvf accepts: the caller then asks FAISS.
bool ScanIvf(const faiss::Index& index, const float* query, int64_t k,
             const std::function<bool(int64_t)>& keep, float* dist, int64_t* labels,
             int nprobe = 0);

// An IVF training sample held as 16-bit floats: half the memory of the floats, which at a million
// places of the 1,624-d descriptor is the difference between a 1 GB and a 507 MB sample beside
// the serving index while a re-embedding trains its new one. Value v of a row is kept as
// fp16(v / 2^exponent()); the exponent follows the largest magnitude appended (the first row's
// puts its largest value near 1, a later row out of range re-encodes the rows held at a larger
// exponent), so no finite row overflows, and each value is kept to fp16's precision relative to
// the largest magnitude held (about 5e-4 of it; what is below 2^-24 of it becomes 0). Decoding
// multiplies by a power of two, exactly.
class HalfRows {
 public:
  HalfRows(int d, int64_t capacity);
  int d() const { return d_; }
  int64_t size() const { return n_; }
  int exponent() const { return exponent_; }
  // Appends one row of d floats (at most capacity rows; std::length_error past it,
  // std::invalid_argument for a value that is not finite).
  void Append(const float* row);
  // Rows [first, first + n) as floats.
  void Decode(int64_t first, int64_t n, float* out) const;
  // The rows' 16-bit codes, d per row (what the codec of TrainIvfFromHalfRows decodes).
  const uint16_t* codes() const { return codes_.data(); }

 private:
  int d_;
  int64_t capacity_;
  int64_t n_ = 0;
  int exponent_ = 0;
  bool scaled_ = false;  // exponent_ set by the first row
  std::vector<uint16_t> codes_;
};

// IndexIVF::train on the rows of `sample`, without ever holding them as floats: the coarse
// k-means fed 4,096 decoded rows at a time (FAISS's own search blocks), then the 8-bit
// quantiser's ranges. FAISS's own ScalarQuantizer::train_residual copies up to 100,000 of the
// rows (drawn by rand_perm, seed 1234) and makes all their residuals at once, 1.3 GB at 1,624-d;
// for QT_8bit with the RS_minmax range statistic (what index.cc builds) the training is each
// dimension's minimum and range over those residuals, computed here from the same rows a block
// at a time. The result is FAISS's training of the decoded rows, to the bit
// (tests/server/ivf_scan_test.cc). An index with a pre-transform (PCA), or of another kind,
// is handed the decoded rows whole.
void TrainIvfFromHalfRows(faiss::Index& owned, faiss::IndexIVFScalarQuantizer& ivf,
                          const HalfRows& sample);

}  // namespace hitpr::server
