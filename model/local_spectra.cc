#include "model/local_spectra.h"

#include <algorithm>
#include <cmath>
#include <complex>
#include <limits>
#include <random>

#include "absl/strings/str_cat.h"
#include "model/polar_spectrum.h"

namespace hitpr::model {

namespace {

struct Column {
  float x, y;
  int count;
};

// The distinct (x, y) columns of the cloud and their point counts, sorted by (x, y); with
// `column_of`, also each point's column (its index in the result).
std::vector<Column> Columns(absl::Span<const float> xyz, std::vector<int>* column_of = nullptr) {
  const std::size_t points = xyz.size() / 3;
  std::vector<std::pair<std::pair<float, float>, int>> xy;  // ((x, y), point)
  xy.reserve(points);
  for (std::size_t i = 0; i < points; ++i)
    xy.push_back({{xyz[3 * i], xyz[3 * i + 1]}, static_cast<int>(i)});
  std::sort(xy.begin(), xy.end());
  if (column_of) column_of->assign(points, 0);
  std::vector<Column> out;
  for (std::size_t i = 0; i < xy.size();) {
    std::size_t j = i;
    while (j < xy.size() && xy[j].first == xy[i].first) {
      if (column_of) (*column_of)[xy[j].second] = static_cast<int>(out.size());
      ++j;
    }
    out.push_back({xy[i].first.first, xy[i].first.second, static_cast<int>(j - i)});
    i = j;
  }
  return out;
}

float SquaredDistance(const float* a, const float* b, int dim) {
  float s = 0;
  for (int k = 0; k < dim; ++k) s += (a[k] - b[k]) * (a[k] - b[k]);
  return s;
}

// Soft assignment (LocalVlad): words beyond kSoftCut in the exponent, a_w < 2e-9 of the
// nearest word's weight, are left out, which moves any value of the VLAD by at most ~2.5e-4
// (the signed root of 2e-9 of a residual, over the block floor), against inter-place
// distances near 1. A block is divided by max(its norm, kSoftBlockFloor), so that a word that
// holds almost no weight stays almost zero instead of jumping to a unit block when its weight
// reaches the cut: the VLAD is continuous in the features.
constexpr double kSoftCut = 20;
constexpr double kSoftBlockFloor = 0.1;

int Nearest(const float* f, absl::Span<const float> codebook, int dim) {
  const int words = static_cast<int>(codebook.size() / dim);
  int best = 0;
  float best_d = std::numeric_limits<float>::infinity();
  for (int w = 0; w < words; ++w) {
    const float d = SquaredDistance(f, codebook.data() + static_cast<std::size_t>(w) * dim, dim);
    if (d < best_d) best_d = d, best = w;
  }
  return best;
}

// LocalSpectra of the cloud's columns; `stride_out` receives the stride of its work bound
// (centre i is column i * stride).
std::vector<float> ColumnSpectra(const std::vector<Column>& columns,
                                 const LocalSpectraOptions& options, int* stride_out) {
  const int per_ring = options.orders + 1, dim = options.feature_dim();
  const double radius = options.radius, step = radius / options.rings;
  // A grid of cells at least `radius` wide over the columns' bounding box (at most
  // kMaxCells a side, so that a cloud of far-flung points cannot ask for a huge grid): a
  // centre's patch lies in the 3 x 3 cells about its own.
  constexpr double kMaxCells = 256;
  double min_x = std::numeric_limits<double>::infinity(), min_y = min_x;
  double max_x = -min_x, max_y = -min_x;
  for (const Column& c : columns) {
    min_x = std::min<double>(min_x, c.x), max_x = std::max<double>(max_x, c.x);
    min_y = std::min<double>(min_y, c.y), max_y = std::max<double>(max_y, c.y);
  }
  if (columns.empty()) return {};
  const double cell = std::max(radius, std::max(max_x - min_x, max_y - min_y) / kMaxCells);
  const int gx = static_cast<int>(std::min(kMaxCells, std::floor((max_x - min_x) / cell))) + 1;
  const int gy = static_cast<int>(std::min(kMaxCells, std::floor((max_y - min_y) / cell))) + 1;
  auto cell_of = [&](double v, double lo, int n) {
    return static_cast<int>(std::clamp(std::floor((v - lo) / cell), 0.0, n - 1.0));
  };
  std::vector<std::vector<int>> grid(static_cast<std::size_t>(gx) * gy);
  for (int i = 0; i < static_cast<int>(columns.size()); ++i) {
    grid[static_cast<std::size_t>(cell_of(columns[i].x, min_x, gx)) * gy +
         cell_of(columns[i].y, min_y, gy)]
        .push_back(i);
  }
  // A bound on the work, for hostile input. Real frames' model inputs (every 25th frame of
  // kitti-bev 00, 02 and 06) have at most 2,937 columns and 3.1 million candidate pairs (a
  // column and one in the 3 x 3 cells about it); 4,096 distinct columns crowded into one patch
  // would have 16.8 million. Beyond kMaxPairs candidate pairs only every stride-th column is a
  // centre (all still count as neighbours).
  constexpr std::size_t kMaxPairs = 8'000'000;
  std::size_t pairs = 0;
  for (const Column& c : columns) {
    const int cx = cell_of(c.x, min_x, gx), cy = cell_of(c.y, min_y, gy);
    for (int ax = std::max(0, cx - 1); ax <= std::min(gx - 1, cx + 1); ++ax)
      for (int ay = std::max(0, cy - 1); ay <= std::min(gy - 1, cy + 1); ++ay)
        pairs += grid[static_cast<std::size_t>(ax) * gy + ay].size();
  }
  const int stride =
      static_cast<int>(std::max<std::size_t>(1, (pairs + kMaxPairs - 1) / kMaxPairs));
  *stride_out = stride;
  const int n = (static_cast<int>(columns.size()) + stride - 1) / stride;
  std::vector<float> out(static_cast<std::size_t>(n) * dim, 0.f);
  const double r2_max = radius * radius;
  // Parallel over centres: each writes its own row (a nested region inside a parallel batch
  // loop runs serially).
#pragma omp parallel
  {
    // Real and imaginary parts apart: a std::complex product goes through __muldc3 (its
    // checks for infinities and NaN), several times slower than the same four products here.
    std::vector<double> c_re(dim), c_im(dim), p_re(per_ring), p_im(per_ring);
#pragma omp for schedule(static)
    for (int i = 0; i < n; ++i) {
      std::fill(c_re.begin(), c_re.end(), 0.0);
      std::fill(c_im.begin(), c_im.end(), 0.0);
      const Column& centre = columns[static_cast<std::size_t>(i) * stride];
      const int cx = cell_of(centre.x, min_x, gx), cy = cell_of(centre.y, min_y, gy);
      for (int ax = std::max(0, cx - 1); ax <= std::min(gx - 1, cx + 1); ++ax) {
        for (int ay = std::max(0, cy - 1); ay <= std::min(gy - 1, cy + 1); ++ay) {
          for (int q : grid[static_cast<std::size_t>(ax) * gy + ay]) {
            const double dx = static_cast<double>(columns[q].x) - centre.x;
            const double dy = static_cast<double>(columns[q].y) - centre.y;
            const double r2 = dx * dx + dy * dy;
            if (r2 > r2_max) continue;
            const double r = std::sqrt(r2);
            // The centre's own column has no azimuth: only its k = 0 term is turn-invariant.
            const double u_re = r > 0 ? dx / r : 0.0, u_im = r > 0 ? -dy / r : 0.0;
            p_re[0] = 1.0, p_im[0] = 0.0;
            for (int k = 1; k < per_ring; ++k) {
              p_re[k] = p_re[k - 1] * u_re - p_im[k - 1] * u_im;
              p_im[k] = p_re[k - 1] * u_im + p_im[k - 1] * u_re;
            }
            const double u = r / step - 0.5;
            const int j0 = static_cast<int>(std::floor(u));
            const double frac = u - j0;
            for (int side = 0; side < 2; ++side) {
              const int j = j0 + side;
              if (j < 0 || j >= options.rings) continue;
              const double w = columns[q].count * (side == 0 ? 1 - frac : frac);
              double* row_re = c_re.data() + static_cast<std::size_t>(j) * per_ring;
              double* row_im = c_im.data() + static_cast<std::size_t>(j) * per_ring;
              for (int k = 0; k < per_ring; ++k) {
                row_re[k] += w * p_re[k];
                row_im[k] += w * p_im[k];
              }
            }
          }
        }
      }
      double norm = 0;
      float* f = out.data() + static_cast<std::size_t>(i) * dim;
      for (int q = 0; q < dim; ++q) {
        const double v = std::sqrt(std::abs(std::complex<double>(c_re[q], c_im[q])));
        f[q] = static_cast<float>(v);
        norm += v * v;
      }
      if (norm > 0) {
        const double inv = 1 / std::sqrt(norm);
        for (int q = 0; q < dim; ++q) f[q] = static_cast<float>(f[q] * inv);
      }
    }
  }
  return out;
}

}  // namespace

std::vector<float> LocalSpectra(absl::Span<const float> xyz, const LocalSpectraOptions& options) {
  int stride = 1;
  return ColumnSpectra(Columns(xyz), options, &stride);
}

std::vector<std::pair<float, float>> LocalSpectraColumns(absl::Span<const float> xyz) {
  std::vector<std::pair<float, float>> out;
  for (const Column& c : Columns(xyz)) out.emplace_back(c.x, c.y);
  return out;
}

std::vector<float> LocalSpectraPerPoint(absl::Span<const float> xyz,
                                        const LocalSpectraOptions& options) {
  const int dim = options.feature_dim();
  std::vector<int> column_of;
  const std::vector<Column> columns = Columns(xyz, &column_of);
  int stride = 1;
  const std::vector<float> rows = ColumnSpectra(columns, options, &stride);
  std::vector<float> out(column_of.size() * dim, 0.f);
  if (rows.empty()) return out;
  const std::size_t n_rows = rows.size() / dim;
  for (std::size_t p = 0; p < column_of.size(); ++p) {
    // Centre i is column i * stride: a column between two centres takes the one before it.
    const std::size_t row = std::min<std::size_t>(column_of[p] / stride, n_rows - 1);
    std::copy_n(rows.data() + row * dim, dim, out.data() + p * dim);
  }
  return out;
}

namespace {

// One k-means run from its seed; `inertia` receives the sum of squared distances of the rows
// to their nearest final word.
std::vector<float> FitOnce(absl::Span<const float> features, int dim, int words, uint64_t seed,
                           int iterations, double* inertia) {
  const std::size_t n = features.size() / dim;
  // Initial words by k-means++ (Arthur and Vassilvitskii): the first a row drawn with the seed,
  // each next one a row drawn with probability proportional to its squared distance to the
  // nearest word so far, so that well-separated clusters each get a word.
  std::mt19937_64 rng(seed);
  std::vector<float> codebook(static_cast<std::size_t>(words) * dim);
  std::vector<double> nearest(n, std::numeric_limits<double>::infinity());
  std::size_t pick = std::uniform_int_distribution<std::size_t>(0, n - 1)(rng);
  for (int w = 0; w < words; ++w) {
    std::copy_n(features.data() + pick * dim, dim,
                codebook.data() + static_cast<std::size_t>(w) * dim);
    if (w + 1 == words) break;
    double total = 0;
    for (std::size_t i = 0; i < n; ++i) {
      nearest[i] = std::min<double>(
          nearest[i], SquaredDistance(features.data() + i * dim,
                                      codebook.data() + static_cast<std::size_t>(w) * dim, dim));
      total += nearest[i];
    }
    if (total <= 0) {  // every row is a word already: any row
      pick = std::uniform_int_distribution<std::size_t>(0, n - 1)(rng);
      continue;
    }
    double target = std::uniform_real_distribution<double>(0, total)(rng);
    pick = n - 1;
    for (std::size_t i = 0; i < n; ++i) {
      target -= nearest[i];
      if (target < 0 && nearest[i] > 0) {
        pick = i;
        break;
      }
    }
  }
  std::vector<double> sums(codebook.size());
  std::vector<std::size_t> counts(words);
  for (int it = 0; it < iterations; ++it) {
    std::fill(sums.begin(), sums.end(), 0.0);
    std::fill(counts.begin(), counts.end(), 0);
    for (std::size_t i = 0; i < n; ++i) {
      const float* f = features.data() + i * dim;
      const int w = Nearest(f, codebook, dim);
      ++counts[w];
      for (int k = 0; k < dim; ++k) sums[static_cast<std::size_t>(w) * dim + k] += f[k];
    }
    for (int w = 0; w < words; ++w) {
      if (counts[w] == 0) continue;  // an empty word keeps its place
      for (int k = 0; k < dim; ++k) {
        codebook[static_cast<std::size_t>(w) * dim + k] =
            static_cast<float>(sums[static_cast<std::size_t>(w) * dim + k] / counts[w]);
      }
    }
  }
  *inertia = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const float* f = features.data() + i * dim;
    *inertia += SquaredDistance(
        f, codebook.data() + static_cast<std::size_t>(Nearest(f, codebook, dim)) * dim, dim);
  }
  return codebook;
}

}  // namespace

absl::StatusOr<std::vector<float>> FitCodebook(absl::Span<const float> features, int dim, int words,
                                               uint64_t seed, int iterations, int restarts,
                                               double* inertia) {
  if (dim <= 0 || words <= 0 || features.size() % dim != 0) {
    return absl::InvalidArgumentError(absl::StrCat("codebook: ", features.size(),
                                                   " feature values in rows of ", dim, ", ", words,
                                                   " words; expected whole rows and words > 0"));
  }
  const std::size_t n = features.size() / dim;
  if (n < static_cast<std::size_t>(words)) {
    return absl::InvalidArgumentError(absl::StrCat("codebook: ", n, " features for ", words,
                                                   " words; expected at least one per word"));
  }
  if (restarts < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("codebook: ", restarts, " restarts; expected at least 1"));
  }
  std::vector<float> best;
  double best_inertia = std::numeric_limits<double>::infinity();
  for (int r = 0; r < restarts; ++r) {
    double e = 0;
    std::vector<float> c = FitOnce(features, dim, words, seed + r, iterations, &e);
    if (e < best_inertia) best_inertia = e, best = std::move(c);
  }
  if (inertia) *inertia = best_inertia;
  return best;
}

std::vector<float> LocalVlad(absl::Span<const float> features, int dim,
                             absl::Span<const float> codebook, double beta) {
  std::vector<double> v(codebook.size(), 0.0);
  const std::size_t n = dim > 0 ? features.size() / dim : 0;
  const std::size_t words = dim > 0 ? codebook.size() / dim : 0;
  std::vector<double> d(words), a(words);
  for (std::size_t i = 0; i < n; ++i) {
    const float* f = features.data() + i * dim;
    if (beta <= 0) {
      const int w = Nearest(f, codebook, dim);
      const float* centre = codebook.data() + static_cast<std::size_t>(w) * dim;
      double* row = v.data() + static_cast<std::size_t>(w) * dim;
      for (int k = 0; k < dim; ++k) row[k] += f[k] - centre[k];
      continue;
    }
    // Soft: a_w = exp(-beta (d_w - d_min)) / sum, every word's residual weighted by a_w.
    double d_min = std::numeric_limits<double>::infinity();
    for (std::size_t w = 0; w < words; ++w) {
      d[w] = SquaredDistance(f, codebook.data() + w * dim, dim);
      d_min = std::min(d_min, d[w]);
    }
    double sum = 0;
    for (std::size_t w = 0; w < words; ++w) {
      const double e = beta * (d[w] - d_min);
      sum += a[w] = e > kSoftCut ? 0.0 : std::exp(-e);
    }
    for (std::size_t w = 0; w < words; ++w) {
      if (a[w] == 0) continue;
      const double weight = a[w] / sum;
      const float* centre = codebook.data() + w * dim;
      double* row = v.data() + w * dim;
      for (int k = 0; k < dim; ++k) row[k] += weight * (f[k] - centre[k]);
    }
  }
  // Signed square root, then each word's block to unit length (soft: divided by max(norm,
  // kSoftBlockFloor)), then the whole.
  double total = 0;
  for (std::size_t w = 0; w < words; ++w) {
    double* row = v.data() + w * dim;
    double norm = 0;
    for (int k = 0; k < dim; ++k) {
      row[k] = std::copysign(std::sqrt(std::abs(row[k])), row[k]);
      norm += row[k] * row[k];
    }
    norm = std::sqrt(norm);
    if (beta > 0) {
      norm = std::max(norm, kSoftBlockFloor);
      for (int k = 0; k < dim; ++k) {
        row[k] /= norm;
        total += row[k] * row[k];
      }
    } else if (norm > 0) {
      const double inv = 1 / norm;
      for (int k = 0; k < dim; ++k) row[k] *= inv;
      total += 1;  // each non-empty block now has unit norm
    }
  }
  std::vector<float> out(v.size(), 0.f);
  if (total > 0) {
    const double inv = 1 / std::sqrt(total);
    for (std::size_t q = 0; q < v.size(); ++q) out[q] = static_cast<float>(v[q] * inv);
  }
  return out;
}

std::vector<float> FuseHandcrafted(const float* network, const HiTPRConfig& config,
                                   absl::Span<const float> xyz, absl::Span<const float> codebook) {
  std::vector<float> polar, local;
  if (config.polar.rings > 0) polar = PolarSpectrum(xyz, config.polar.rings, config.polar.orders);
  if (config.local.words > 0) {
    const LocalSpectraOptions& o = config.local;
    local = LocalVlad(LocalSpectra(xyz, o), o.feature_dim(), codebook, o.beta);
  }
  return FuseDescriptor(network, config.net_dim(), polar, config.polar.weight, local,
                        config.local.weight);
}

}  // namespace hitpr::model
