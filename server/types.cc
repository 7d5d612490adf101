#include "server/types.h"

#include <ostream>
#include <string>

#include "absl/strings/str_cat.h"

namespace hitpr::server {

namespace {

// "a, b or c" of the names of `all`.
template <typename E, std::size_t N>
std::string Expected(const E (&all)[N], const char* (*name)(E)) {
  std::string out;
  for (std::size_t i = 0; i < N; ++i)
    absl::StrAppend(&out, i == 0 ? "" : i + 1 == N ? " or " : ", ", name(all[i]));
  return out;
}

template <typename E, std::size_t N>
absl::StatusOr<E> ParseName(absl::string_view name, absl::string_view field, const E (&all)[N],
                            const char* (*to_name)(E)) {
  for (E e : all)
    if (name == to_name(e)) return e;
  return absl::InvalidArgumentError(
      absl::StrCat(field, " '", name, "'; expected ", Expected(all, to_name)));
}

}  // namespace

const char* PipelineName(Pipeline p) {
  switch (p) {
    case Pipeline::kPnv:
      return "pnv";
    case Pipeline::kBev:
      return "bev";
    case Pipeline::kBevDisc:
      return "bev-disc";
  }
  return "unknown";
}

absl::StatusOr<Pipeline> ParsePipeline(absl::string_view name, absl::string_view field) {
  return ParseName(name, field, kPipelines, &PipelineName);
}

const char* IndexTypeName(IndexType t) {
  switch (t) {
    case IndexType::kAuto:
      return "auto";
    case IndexType::kFlat:
      return "flat";
    case IndexType::kHnsw:
      return "hnsw";
    case IndexType::kIvf:
      return "ivf";
  }
  return "unknown";
}

absl::StatusOr<IndexType> ParseIndexType(absl::string_view name, absl::string_view field) {
  return ParseName(name, field, kIndexTypes, &IndexTypeName);
}

std::ostream& operator<<(std::ostream& os, Pipeline p) { return os << PipelineName(p); }
std::ostream& operator<<(std::ostream& os, IndexType t) { return os << IndexTypeName(t); }

}  // namespace hitpr::server
