#pragma once

// A recall@N line plot (N = 1..25) as a PNG: one coloured line per method, axes with ticks,
// a legend. Rendered with a built-in 5x7 pixel font (upper-case letters, digits, a few signs).

#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace hitpr::model::eval {

struct Series {
  std::string label;
  std::vector<double> recall;  // percent, [0] = recall@1
};

absl::StatusOr<std::string> PlotRecallPng(const std::vector<Series>& series,
                                          const std::string& title);

// Lines through (x, y) points, y in 0..100 and x in 0..x_max (e.g. a precision-recall curve in
// percent, or recall against training step with x_max = the last step).
struct Curve {
  std::string label;
  std::vector<double> x, y;
};
absl::StatusOr<std::string> PlotCurvesPng(const std::vector<Curve>& curves,
                                          const std::string& title, const std::string& x_label,
                                          const std::string& y_label, double x_max = 100);

}  // namespace hitpr::model::eval
