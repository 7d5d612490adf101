#include "server/ivf_scan.h"

#include <faiss/IndexFlat.h>
#include <faiss/IndexIVFFlat.h>
#include <faiss/IndexPreTransform.h>
#include <faiss/IndexScalarQuantizer.h>
#include <faiss/VectorTransform.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <random>
#include <stdexcept>
#include <vector>

namespace hitpr::server {
namespace {

using idx_t = faiss::Index::idx_t;

// n unit vectors around 40 centres, so that the lists differ in size as real maps' do.
std::vector<float> Clustered(int n, int d, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> g;
  std::vector<float> centres(static_cast<std::size_t>(40) * d);
  for (float& c : centres) c = g(rng);
  std::vector<float> v(static_cast<std::size_t>(n) * d);
  for (int i = 0; i < n; ++i) {
    const std::size_t c = rng() % 40;
    double norm = 0;
    for (int j = 0; j < d; ++j) norm += std::pow(v[i * d + j] = centres[c * d + j] + g(rng), 2);
    for (int j = 0; j < d; ++j) v[i * d + j] /= static_cast<float>(std::sqrt(norm));
  }
  return v;
}

struct Built {
  std::unique_ptr<faiss::Index> index;
  faiss::IndexIVF* ivf = nullptr;
};

// An IVF-SQ8 inner-product index of `base` (ids 1000 + row), optionally after PCA to pca_dim.
Built Build(const std::vector<float>& base, int d, bool by_residual, int pca_dim = 0) {
  const int n = static_cast<int>(base.size()) / d;
  const int code_d = pca_dim > 0 ? pca_dim : d;
  auto* quantizer = new faiss::IndexFlatIP(code_d);
  auto* ivf =
      new faiss::IndexIVFScalarQuantizer(quantizer, code_d, 32, faiss::ScalarQuantizer::QT_8bit,
                                         faiss::METRIC_INNER_PRODUCT, by_residual);
  ivf->own_fields = true;
  Built b;
  b.ivf = ivf;
  if (pca_dim > 0) {
    auto* pre = new faiss::IndexPreTransform(new faiss::PCAMatrix(d, pca_dim), ivf);
    pre->own_fields = true;
    b.index.reset(pre);
  } else {
    b.index.reset(ivf);
  }
  b.index->train(n, base.data());
  std::vector<idx_t> ids(n);
  for (int i = 0; i < n; ++i) ids[i] = 1000 + i;
  b.index->add_with_ids(n, base.data(), ids.data());
  return b;
}

// ScanIvf against FAISS's own search of the same index: the same labels in the same order, and
// the same scores up to float rounding.
void ExpectSameAsFaiss(const Built& b, const std::vector<float>& queries, int d, int k) {
  const int nq = static_cast<int>(queries.size()) / d;
  for (int q = 0; q < nq; ++q) {
    std::vector<float> fd(k), md(k);
    std::vector<idx_t> fl(k), ml(k);
    b.index->search(1, &queries[q * d], k, fd.data(), fl.data());
    ASSERT_TRUE(ScanIvf(*b.index, &queries[q * d], k, {}, md.data(), ml.data()));
    for (int i = 0; i < k; ++i) {
      ASSERT_EQ(ml[i], fl[i]) << "query " << q << " rank " << i;
      if (fl[i] >= 0) {
        EXPECT_NEAR(md[i], fd[i], 1e-4) << "query " << q << " rank " << i;
      }
    }
  }
}

TEST(IvfScanTest, DotProductsMatchADoubleLoopAtEveryLength) {
  std::mt19937_64 rng(3);
  std::normal_distribution<float> g;
  for (int n = 0; n <= 70; ++n) {
    std::vector<float> a(n), b(n);
    std::vector<uint8_t> c(n);
    double want_f = 0, want_b = 0;
    for (int i = 0; i < n; ++i) {
      a[i] = g(rng);
      b[i] = g(rng);
      c[i] = static_cast<uint8_t>(rng() % 256);
      want_f += static_cast<double>(a[i]) * b[i];
      want_b += static_cast<double>(a[i]) * c[i];
    }
    EXPECT_NEAR(DotFloats(a.data(), b.data(), n), want_f, 1e-4) << n;
    EXPECT_NEAR(DotBytes(a.data(), c.data(), n), want_b, 1e-2) << n;
  }
}

TEST(IvfScanTest, FindsWhatFaissFindsByResidualOrNot) {
  for (int d : {37, 200}) {
    const auto base = Clustered(3000, d, 1);
    const auto queries = Clustered(25, d, 2);
    for (bool residual : {true, false}) {
      SCOPED_TRACE(testing::Message() << "d " << d << " residual " << residual);
      Built b = Build(base, d, residual);
      ASSERT_TRUE(CanScanIvf(*b.index));
      for (int nprobe : {1, 4, 32}) {
        b.ivf->nprobe = nprobe;
        ExpectSameAsFaiss(b, queries, d, 10);
      }
    }
  }
}

TEST(IvfScanTest, FindsWhatFaissFindsAfterPca) {
  const int d = 64;
  const auto base = Clustered(3000, d, 4);
  const auto queries = Clustered(25, d, 5);
  Built b = Build(base, d, true, 16);
  ASSERT_TRUE(CanScanIvf(*b.index));
  b.ivf->nprobe = 6;
  ExpectSameAsFaiss(b, queries, d, 20);
}

TEST(IvfScanTest, PadsWithMinusOneWhenTheProbedListsHoldFewerThanK) {
  const int d = 24;
  const auto base = Clustered(1500, d, 6);
  Built b = Build(base, d, true);
  b.ivf->nprobe = 1;
  const int k = 1500;  // more than any one list holds
  std::vector<float> md(k);
  std::vector<idx_t> ml(k);
  ScanIvf(*b.index, base.data(), k, {}, md.data(), ml.data());
  int found = 0;
  while (found < k && ml[found] >= 0) ++found;
  EXPECT_GT(found, 0);
  EXPECT_LT(found, k);
  for (int i = found; i < k; ++i) EXPECT_EQ(ml[i], -1);
  ExpectSameAsFaiss(b, std::vector<float>(base.begin(), base.begin() + 3 * d), d, k);
}

TEST(IvfScanTest, TheFilterGivesTheBestThatPassOfAllProbedCandidates) {
  const int d = 40;
  const auto base = Clustered(3000, d, 7);
  const auto queries = Clustered(10, d, 8);
  Built b = Build(base, d, true);
  b.ivf->nprobe = 5;
  auto keep = [](int64_t id) { return id % 3 == 0; };
  for (int q = 0; q < 10; ++q) {
    // Every candidate of the probed lists from FAISS, then the filter: the independent answer.
    const int all = 3000;
    std::vector<float> fd(all);
    std::vector<idx_t> fl(all);
    b.index->search(1, &queries[q * d], all, fd.data(), fl.data());
    std::vector<idx_t> want;
    for (int i = 0; i < all && static_cast<int>(want.size()) < 10; ++i) {
      if (fl[i] >= 0 && keep(fl[i])) want.push_back(fl[i]);
    }
    ASSERT_EQ(want.size(), 10u);
    std::vector<float> md(10);
    std::vector<idx_t> ml(10);
    ScanIvf(*b.index, &queries[q * d], 10, keep, md.data(), ml.data());
    EXPECT_EQ(std::vector<idx_t>(ml.begin(), ml.end()), want) << "query " << q;
  }
}

// An untrained IVF index of 8-bit codes by inner product, as index.cc builds.
std::unique_ptr<faiss::IndexIVFScalarQuantizer> Ivf8(int d, int nlist) {
  auto ivf = std::make_unique<faiss::IndexIVFScalarQuantizer>(new faiss::IndexFlatIP(d), d, nlist,
                                                              faiss::ScalarQuantizer::QT_8bit,
                                                              faiss::METRIC_INNER_PRODUCT);
  ivf->own_fields = true;
  return ivf;
}

// Two trained indexes make the same codes of x's first 100 rows (in a's lists).
void ExpectSameCodes(const faiss::IndexIVFScalarQuantizer& a,
                     const faiss::IndexIVFScalarQuantizer& b, const float* x) {
  std::vector<idx_t> lists(100);
  a.quantizer->assign(100, x, lists.data());
  std::vector<uint8_t> ca(100 * a.code_size), cb(ca.size());
  a.encode_vectors(100, x, lists.data(), ca.data());
  b.encode_vectors(100, x, lists.data(), cb.data());
  EXPECT_EQ(ca, cb);
}

// A sample held at 16 bits decodes each value to fp16's precision of its row's scale, and a
// row of a much larger scale re-encodes the rows held, so that neither overflows.
TEST(IvfScanTest, HalfRowsKeepEachRowToSixteenBitPrecision) {
  const int d = 16;
  std::mt19937_64 rng(3);
  std::normal_distribution<float> g;
  std::vector<std::vector<float>> rows;
  for (float scale : {0.0f, 1e-3f, 1.0f, 3e4f, 1e9f, 2.0f, 1e30f, 1e-20f}) {
    std::vector<float> r(d);
    for (float& v : r) v = g(rng) * scale;
    rows.push_back(r);
  }
  HalfRows half(d, static_cast<int64_t>(rows.size()));
  for (const auto& r : rows) half.Append(r.data());
  EXPECT_EQ(half.size(), static_cast<int64_t>(rows.size()));
  EXPECT_THROW(half.Append(rows[0].data()), std::length_error);
  HalfRows finite(2, 2);
  const float nan_row[2] = {0.5f, std::nanf("")}, inf_row[2] = {HUGE_VALF, 1.0f};
  EXPECT_THROW(finite.Append(nan_row), std::invalid_argument);
  EXPECT_THROW(finite.Append(inf_row), std::invalid_argument);
  EXPECT_EQ(finite.size(), 0);
  std::vector<float> out(rows.size() * d);
  half.Decode(0, half.size(), out.data());
  // The largest row sets the exponent: every value within fp16's rounding (2^-11) of it, or
  // of the value where it is below the scale's largest.
  float top = 0;
  for (const auto& r : rows)
    for (float v : r) top = std::max(top, std::fabs(v));
  for (std::size_t i = 0; i < rows.size(); ++i) {
    for (int j = 0; j < d; ++j) {
      const float v = rows[i][j], w = out[i * d + j];
      EXPECT_TRUE(std::isfinite(w)) << i << "," << j;
      if (std::fabs(v) > top * 1e-4f) {
        // Re-encoded once per raise: within two roundings.
        EXPECT_NEAR(w, v, std::fabs(v) * 2.0f / 2048.0f) << "row " << i << ", value " << j;
      }
    }
  }
  // A row of the map's own scale, alone, comes back to fp16's precision; a value fp16 holds
  // exactly comes back exactly.
  HalfRows one(4, 1);
  const float exact[4] = {0.5f, -0.25f, 0.75f, 1.0f / 1024};
  one.Append(exact);
  float back[4];
  one.Decode(0, 1, back);
  for (int j = 0; j < 4; ++j) EXPECT_EQ(back[j], exact[j]);
}

// Training from a 16-bit sample is FAISS's own training on the sample's rows as floats, to the
// bit: the coarse centroids, the quantiser's ranges, the codes. Below and above FAISS's
// 100,000-row subsample of the quantiser's training, and for a map whose rows' scale raises
// the sample's exponent.
TEST(IvfScanTest, TrainingFromHalfRowsIsFaisssTrainingOfTheDecodedRows) {
  const int d = 8;
  for (int n : {3000, 130000}) {
    for (float scale : {1.0f, 1e6f}) {
      SCOPED_TRACE(testing::Message() << n << " rows, scale " << scale);
      auto x = Clustered(n, d, 11);
      // The scale reaches the sample after its first rows, raising its exponent.
      for (std::size_t i = static_cast<std::size_t>(d) * 10; i < x.size(); ++i) x[i] *= scale;
      HalfRows half(d, n);
      for (int i = 0; i < n; ++i) half.Append(x.data() + static_cast<std::size_t>(i) * d);
      std::vector<float> decoded(x.size());
      half.Decode(0, n, decoded.data());
      auto faiss_own = Ivf8(d, 32);
      faiss_own->train(n, decoded.data());
      auto from_half = Ivf8(d, 32);
      TrainIvfFromHalfRows(*from_half, *from_half, half);
      ASSERT_TRUE(from_half->is_trained);
      ASSERT_EQ(from_half->quantizer->ntotal, 32);
      std::vector<float> a(32 * d), b(32 * d);
      faiss_own->quantizer->reconstruct_n(0, 32, a.data());
      from_half->quantizer->reconstruct_n(0, 32, b.data());
      EXPECT_EQ(a, b);
      EXPECT_EQ(from_half->sq.trained, faiss_own->sq.trained);
      ExpectSameCodes(*faiss_own, *from_half, decoded.data());
    }
  }
}

// With a pre-transform (PCA) the sample is decoded and handed to the index's own training.
TEST(IvfScanTest, TrainingFromHalfRowsWithPcaIsTheIndexsOwnOnTheDecodedRows) {
  const int d = 16, n = 4000;
  const auto x = Clustered(n, d, 5);
  HalfRows half(d, n);
  for (int i = 0; i < n; ++i) half.Append(x.data() + static_cast<std::size_t>(i) * d);
  std::vector<float> decoded(x.size());
  half.Decode(0, n, decoded.data());
  auto make = [&](faiss::IndexIVFScalarQuantizer** ivf) {
    auto* quantizer = new faiss::IndexFlatIP(8);
    *ivf = new faiss::IndexIVFScalarQuantizer(quantizer, 8, 16, faiss::ScalarQuantizer::QT_8bit,
                                              faiss::METRIC_INNER_PRODUCT);
    (*ivf)->own_fields = true;
    auto pre = std::make_unique<faiss::IndexPreTransform>(new faiss::PCAMatrix(d, 8), *ivf);
    pre->own_fields = true;
    return pre;
  };
  faiss::IndexIVFScalarQuantizer *ivf_a = nullptr, *ivf_b = nullptr;
  auto own = make(&ivf_a);
  own->train(n, decoded.data());
  auto from_half = make(&ivf_b);
  TrainIvfFromHalfRows(*from_half, *ivf_b, half);
  ASSERT_TRUE(from_half->is_trained);
  std::vector<float> a(16 * 8), b(16 * 8);
  ivf_a->quantizer->reconstruct_n(0, 16, a.data());
  ivf_b->quantizer->reconstruct_n(0, 16, b.data());
  EXPECT_EQ(a, b);
  EXPECT_EQ(ivf_a->sq.trained, ivf_b->sq.trained);
}

TEST(IvfScanTest, OtherIndexKindsAreLeftToFaiss) {
  const int d = 16;
  faiss::IndexFlatIP quantizer(d);
  faiss::IndexIVFFlat flat_lists(&quantizer, d, 8, faiss::METRIC_INNER_PRODUCT);
  EXPECT_FALSE(CanScanIvf(flat_lists));
  faiss::IndexFlatL2 l2_quantizer(d);
  faiss::IndexIVFScalarQuantizer l2(&l2_quantizer, d, 8, faiss::ScalarQuantizer::QT_8bit,
                                    faiss::METRIC_L2);
  EXPECT_FALSE(CanScanIvf(l2));
  faiss::IndexIVFScalarQuantizer four_bit(&quantizer, d, 8, faiss::ScalarQuantizer::QT_4bit,
                                          faiss::METRIC_INNER_PRODUCT);
  EXPECT_FALSE(CanScanIvf(four_bit));
  faiss::IndexIVFScalarQuantizer untrained(&quantizer, d, 8, faiss::ScalarQuantizer::QT_8bit,
                                           faiss::METRIC_INNER_PRODUCT);
  EXPECT_FALSE(CanScanIvf(untrained));
  faiss::IndexFlatIP flat(d);
  EXPECT_FALSE(CanScanIvf(flat));
  float dist = 0;
  int64_t label = 0;
  const std::vector<float> query(d, 0.25f);
  EXPECT_FALSE(ScanIvf(flat, query.data(), 1, {}, &dist, &label));
  EXPECT_EQ(label, -1);
}

}  // namespace
}  // namespace hitpr::server
