#include "model/eval/plot.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <map>

#include "absl/strings/str_cat.h"
#include "pointcloud/bev.h"

namespace hitpr::model::eval {

namespace {

// 5x7 glyphs, one byte per row, bit 4 = leftmost column.
const std::map<char, std::array<uint8_t, 7>>& Font() {
  static const std::map<char, std::array<uint8_t, 7>> f = {
      {'0', {14, 17, 19, 21, 25, 17, 14}}, {'1', {4, 12, 4, 4, 4, 4, 14}},
      {'2', {14, 17, 1, 2, 4, 8, 31}},     {'3', {31, 2, 4, 2, 1, 17, 14}},
      {'4', {2, 6, 10, 18, 31, 2, 2}},     {'5', {31, 16, 30, 1, 1, 17, 14}},
      {'6', {6, 8, 16, 30, 17, 17, 14}},   {'7', {31, 1, 2, 4, 8, 8, 8}},
      {'8', {14, 17, 17, 14, 17, 17, 14}}, {'9', {14, 17, 17, 15, 1, 2, 12}},
      {'A', {14, 17, 17, 31, 17, 17, 17}}, {'B', {30, 17, 17, 30, 17, 17, 30}},
      {'C', {14, 17, 16, 16, 16, 17, 14}}, {'D', {28, 18, 17, 17, 17, 18, 28}},
      {'E', {31, 16, 16, 30, 16, 16, 31}}, {'F', {31, 16, 16, 30, 16, 16, 16}},
      {'G', {14, 17, 16, 23, 17, 17, 15}}, {'H', {17, 17, 17, 31, 17, 17, 17}},
      {'I', {14, 4, 4, 4, 4, 4, 14}},      {'J', {7, 2, 2, 2, 2, 18, 12}},
      {'K', {17, 18, 20, 24, 20, 18, 17}}, {'L', {16, 16, 16, 16, 16, 16, 31}},
      {'M', {17, 27, 21, 21, 17, 17, 17}}, {'N', {17, 17, 25, 21, 19, 17, 17}},
      {'O', {14, 17, 17, 17, 17, 17, 14}}, {'P', {30, 17, 17, 30, 16, 16, 16}},
      {'Q', {14, 17, 17, 17, 21, 18, 13}}, {'R', {30, 17, 17, 30, 20, 18, 17}},
      {'S', {15, 16, 16, 14, 1, 1, 30}},   {'T', {31, 4, 4, 4, 4, 4, 4}},
      {'U', {17, 17, 17, 17, 17, 17, 14}}, {'V', {17, 17, 17, 17, 17, 10, 4}},
      {'W', {17, 17, 17, 21, 21, 21, 10}}, {'X', {17, 17, 10, 4, 10, 17, 17}},
      {'Y', {17, 17, 10, 4, 4, 4, 4}},     {'Z', {31, 1, 2, 4, 8, 16, 31}},
      {'.', {0, 0, 0, 0, 0, 12, 12}},      {'-', {0, 0, 0, 31, 0, 0, 0}},
      {'%', {24, 25, 2, 4, 8, 19, 3}},     {'@', {14, 17, 23, 21, 23, 16, 14}},
      {':', {0, 12, 12, 0, 12, 12, 0}},    {'/', {1, 1, 2, 4, 8, 16, 16}},
      {'(', {2, 4, 8, 8, 8, 4, 2}},        {')', {8, 4, 2, 2, 2, 4, 8}},
      {'+', {0, 4, 4, 31, 4, 4, 0}},       {'_', {0, 0, 0, 0, 0, 0, 31}},
      {',', {0, 0, 0, 0, 12, 4, 8}},       {' ', {0, 0, 0, 0, 0, 0, 0}}};
  return f;
}

struct Canvas {
  int w, h;
  std::vector<uint8_t> rgb;
  Canvas(int width, int height)
      : w(width), h(height), rgb(static_cast<std::size_t>(width) * height * 3, 255) {}
  void Set(int x, int y, std::array<uint8_t, 3> c) {
    if (x < 0 || y < 0 || x >= w || y >= h) return;
    std::copy(c.begin(), c.end(), rgb.begin() + (static_cast<std::size_t>(y) * w + x) * 3);
  }
  void Line(double x0, double y0, double x1, double y1, std::array<uint8_t, 3> c, int thick = 1) {
    const int steps = static_cast<int>(std::max(std::fabs(x1 - x0), std::fabs(y1 - y0))) + 1;
    for (int i = 0; i <= steps; ++i) {
      const double t = static_cast<double>(i) / steps;
      const int x = static_cast<int>(std::lround(x0 + t * (x1 - x0)));
      const int y = static_cast<int>(std::lround(y0 + t * (y1 - y0)));
      for (int dx = -(thick / 2); dx <= thick / 2; ++dx)
        for (int dy = -(thick / 2); dy <= thick / 2; ++dy) Set(x + dx, y + dy, c);
    }
  }
  void Text(int x, int y, const std::string& s, std::array<uint8_t, 3> c, int scale = 2) {
    for (char ch : s) {
      auto it = Font().find(static_cast<char>(std::toupper(static_cast<unsigned char>(ch))));
      if (it != Font().end()) {
        for (int r = 0; r < 7; ++r)
          for (int col = 0; col < 5; ++col)
            if (it->second[r] & (16 >> col))
              for (int a = 0; a < scale; ++a)
                for (int b = 0; b < scale; ++b) Set(x + col * scale + a, y + r * scale + b, c);
      }
      x += 6 * scale;
    }
  }
};

}  // namespace

const std::array<std::array<uint8_t, 3>, 6> kColours = {
    {{31, 119, 180}, {255, 127, 14}, {44, 160, 44}, {214, 39, 40}, {148, 103, 189}, {140, 86, 75}}};

absl::StatusOr<std::string> PlotCurvesPng(const std::vector<Curve>& curves,
                                          const std::string& title, const std::string& x_label,
                                          const std::string& y_label, double x_max) {
  if (!(x_max > 0) || !std::isfinite(x_max)) {
    return absl::InvalidArgumentError(absl::StrCat("plot: x_max = ", x_max, "; expected > 0"));
  }
  Canvas c(800, 520);
  const int left = 70, right = 780, top = 50, bottom = 460;
  auto px = [&](double v) { return left + (right - left) * std::clamp(v, 0.0, x_max) / x_max; };
  auto py = [&](double v) { return bottom - (bottom - top) * std::clamp(v, 0.0, 100.0) / 100.0; };
  const std::array<uint8_t, 3> grey = {200, 200, 200}, black = {0, 0, 0};
  for (int v = 0; v <= 100; v += 10) {
    c.Line(left, py(v), right, py(v), grey);
    c.Text(left - 40, static_cast<int>(py(v)) - 7, absl::StrCat(v), black);
  }
  for (int i = 0; i <= 10; ++i) {
    const double v = x_max * i / 10;
    const std::string label = absl::StrCat(std::round(v * 10) / 10);
    c.Line(px(v), bottom, px(v), bottom + 5, black);
    c.Text(static_cast<int>(px(v)) - 3 * static_cast<int>(label.size()), bottom + 10, label, black);
  }
  c.Line(left, bottom, right, bottom, black);
  c.Line(left, top, left, bottom, black);
  c.Text(right - 12 * static_cast<int>(title.size()), 14, title, black);
  c.Text((left + right) / 2 - 6 * static_cast<int>(x_label.size()), bottom + 32, x_label, black);
  c.Text(8, top - 24, y_label, black);
  for (std::size_t k = 0; k < curves.size(); ++k) {
    const auto& s = curves[k];
    const auto colour = kColours[k % kColours.size()];
    for (std::size_t i = 1; i < std::min(s.x.size(), s.y.size()); ++i) {
      c.Line(px(s.x[i - 1]), py(s.y[i - 1]), px(s.x[i]), py(s.y[i]), colour, 3);
    }
    const int ly = bottom - 30 - 22 * static_cast<int>(curves.size() - 1 - k);
    c.Line(left + 30, ly + 7, left + 60, ly + 7, colour, 3);
    c.Text(left + 68, ly, s.label.substr(0, 40), black);
  }
  return pointcloud::EncodeRgb8Png(c.h, c.w, c.rgb);
}

absl::StatusOr<std::string> PlotRecallPng(const std::vector<Series>& series,
                                          const std::string& title) {
  Canvas c(800, 520);
  const int left = 70, right = 780, top = 50, bottom = 460;
  double lo = 100;
  for (const auto& s : series)
    for (double v : s.recall) lo = std::min(lo, v);
  lo = std::max(0.0, std::floor(lo / 10) * 10 - 10);
  const int n = 25;
  auto px = [&](int i) { return left + (right - left) * (i - 1) / double(n - 1); };
  auto py = [&](double v) { return bottom - (bottom - top) * (v - lo) / (100 - lo); };
  const std::array<uint8_t, 3> grey = {200, 200, 200}, black = {0, 0, 0};
  for (double v = lo; v <= 100.001; v += 10) {
    c.Line(left, py(v), right, py(v), grey);
    c.Text(left - 40, static_cast<int>(py(v)) - 7, absl::StrCat(static_cast<int>(v)), black);
  }
  for (int i = 1; i <= n; i += (i == 1 ? 4 : 5)) {
    c.Line(px(i), bottom, px(i), bottom + 5, black);
    c.Text(static_cast<int>(px(i)) - 6, bottom + 10, absl::StrCat(i), black);
  }
  c.Line(left, bottom, right, bottom, black);
  c.Line(left, top, left, bottom, black);
  c.Text(right - 12 * static_cast<int>(title.size()), 14, title, black);
  c.Text((left + right) / 2 - 60, bottom + 32, "TOP N CANDIDATES", black);
  c.Text(8, top - 24, "RECALL@N %", black);
  for (std::size_t k = 0; k < series.size(); ++k) {
    const auto& s = series[k];
    const auto colour = kColours[k % kColours.size()];
    for (int i = 1; i < std::min<int>(n, static_cast<int>(s.recall.size())); ++i) {
      c.Line(px(i), py(s.recall[i - 1]), px(i + 1), py(s.recall[i]), colour, 3);
    }
    const int ly = bottom - 30 - 22 * static_cast<int>(series.size() - 1 - k);
    c.Line(left + 380, ly + 7, left + 410, ly + 7, colour, 3);
    c.Text(left + 418, ly, s.label.substr(0, 28), black);
  }
  return pointcloud::EncodeRgb8Png(c.h, c.w, c.rgb);
}

}  // namespace hitpr::model::eval
