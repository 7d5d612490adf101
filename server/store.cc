#include "server/store.h"

#include <cmath>
#include <cstring>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/status.h"
#include "common/strings.h"
#include "pointcloud/sensors.h"

namespace hitpr::server {

const char* JobKindName(JobKind kind) {
  switch (kind) {
    case JobKind::kReembed:
      return "reembed";
  }
  return "unknown";
}

const char* JobStateName(JobState state) {
  switch (state) {
    case JobState::kRunning:
      return "running";
    case JobState::kDone:
      return "done";
    case JobState::kFailed:
      return "failed";
  }
  return "unknown";
}

absl::StatusOr<JobKind> ParseJobKind(absl::string_view name) {
  if (name == "reembed") return JobKind::kReembed;
  return absl::DataLossError(
      absl::StrCat("job kind ", Quoted(name), " is unknown; expected reembed"));
}

absl::StatusOr<JobState> ParseJobState(absl::string_view name) {
  for (JobState s : {JobState::kRunning, JobState::kDone, JobState::kFailed})
    if (name == JobStateName(s)) return s;
  return absl::DataLossError(
      absl::StrCat("job state ", Quoted(name), " is unknown; expected running, done or failed"));
}

const char* StoreKindName(StoreKind kind) {
  switch (kind) {
    case StoreKind::kSqlite:
      return "sqlite";
    case StoreKind::kPostgres:
      return "postgres";
  }
  return "unknown";
}

InsertResult KeyAlreadyUsed(const PlaceRecord& p, std::pair<uint64_t, uint64_t> existing) {
  if (existing.second == p.content_hash) return {absl::OkStatus(), existing.first, true};
  InsertResult r;
  r.status = absl::InvalidArgumentError(
      absl::StrCat("idempotency_key ", Quoted(p.idempotency_key), " was already used in map ",
                   Quoted(p.map), " for a place with other content (place ", existing.first, ")"));
  return r;
}

std::string RedactUrl(const std::string& url) {
  // scheme://user:password@host...: the password goes; so does a password= parameter.
  std::string out = url;
  const auto scheme = out.find("://");
  if (scheme != std::string::npos) {
    const auto at = out.find('@', scheme + 3);
    const auto colon = out.find(':', scheme + 3);
    if (at != std::string::npos && colon != std::string::npos && colon < at) {
      out.replace(colon + 1, at - colon - 1, "***");
    }
  }
  for (std::size_t p = out.find("password="); p != std::string::npos;
       p = out.find("password=", p + 1)) {
    const std::size_t from = p + 9;
    const std::size_t to = out.find('&', from);
    out.replace(from, (to == std::string::npos ? out.size() : to) - from, "***");
  }
  return out;
}

// Attributes as a blob: for each pair, u32 key length, key, u32 value length, value.
std::string EncodeAttributes(const Attributes& a) {
  std::string out;
  for (const auto& [k, v] : a) {
    for (const std::string* s : {&k, &v}) {
      const uint32_t n = static_cast<uint32_t>(s->size());
      out.append(reinterpret_cast<const char*>(&n), 4);
      out.append(*s);
    }
  }
  return out;
}

Attributes DecodeAttributes(const std::string& blob) {
  Attributes a;
  std::size_t pos = 0;
  auto next = [&](std::string* s) {
    if (pos + 4 > blob.size()) return false;
    uint32_t n;
    std::memcpy(&n, blob.data() + pos, 4);
    pos += 4;
    if (pos + n > blob.size()) return false;
    s->assign(blob.data() + pos, n);
    pos += n;
    return true;
  };
  std::string k, v;
  while (next(&k) && next(&v)) a.emplace_back(k, v);
  return a;
}

std::string EncodeSettings(const MapSettings& s) {
  return absl::StrCat(
      "pipeline=", PipelineName(s.pipeline), ";index_type=", IndexTypeName(s.index_type),
      ";hnsw_m=", s.hnsw_m, ";ivf_nlist=", s.ivf_nlist, ";ivf_nprobe=", s.ivf_nprobe,
      ";pca_dim=", s.pca_dim, ";store_geometry=", s.store_geometry ? 1 : 0,
      ";store_source=", s.store_source ? 1 : 0, ";verify_min_fitness=", s.verify_min_fitness,
      ";verify_max_rmse=", s.verify_max_rmse, ";verify_max_ambiguity=", s.verify_max_ambiguity,
      ";verify_min_overlap=", s.verify_min_overlap, s.sensor.empty() ? "" : ";sensor=", s.sensor,
      s.verify_dof == 4 ? "" : ";verify_dof=", s.verify_dof == 4 ? "" : absl::StrCat(s.verify_dof),
      s.place_views == 0 ? "" : ";place_views=",
      s.place_views == 0 ? "" : absl::StrCat(s.place_views));
}

absl::StatusOr<MapSettings> DecodeSettings(const std::string& text) {
  MapSettings s;
  for (absl::string_view kv : absl::StrSplit(text, ';', absl::SkipEmpty())) {
    std::vector<std::string> p = absl::StrSplit(kv, absl::MaxSplits('=', 1));
    if (p.size() != 2) return absl::DataLossError(absl::StrCat("map settings '", text, "'"));
    int* ints[] = {&s.hnsw_m, &s.ivf_nlist, &s.ivf_nprobe, &s.pca_dim};
    const char* names[] = {"hnsw_m", "ivf_nlist", "ivf_nprobe", "pca_dim"};
    // A stored name the server does not know is damage, not a bad request.
    auto damaged = [&](const absl::Status& bad) { return absl::DataLossError(bad.message()); };
    if (p[0] == "pipeline") {
      auto v = ParsePipeline(p[1], absl::StrCat("map settings '", text, "': pipeline"));
      if (!v.ok()) return damaged(v.status());
      s.pipeline = *v;
      continue;
    }
    if (p[0] == "index_type") {
      auto v = ParseIndexType(p[1], absl::StrCat("map settings '", text, "': index_type"));
      if (!v.ok()) return damaged(v.status());
      s.index_type = *v;
      continue;
    }
    if (p[0] == "verify_dof") {  // 4-degree maps have none
      if (p[1] != "6") {
        return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
      }
      s.verify_dof = 6;
      continue;
    }
    if (p[0] == "place_views") {  // maps without place views have none
      int n = 0;
      if (!absl::SimpleAtoi(p[1], &n) || n < 1 || n > MapSettings::kMaxPlaceViews) {
        return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
      }
      s.place_views = n;
      continue;
    }
    if (p[0] == "sensor") {  // maps made without a profile have none
      auto v = pointcloud::FindSensorProfile(p[1], absl::StrCat("map settings '", text, "'"));
      if (!v.ok()) return damaged(v.status());
      s.sensor = p[1];
      continue;
    }
    // Maps created before verification have none of the next three (defaults), nor
    // store_source (from re-embedding).
    if (p[0] == "store_geometry" || p[0] == "store_source") {
      if (p[1] != "0" && p[1] != "1") {
        return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
      }
      (p[0] == "store_geometry" ? s.store_geometry : s.store_source) = p[1] == "1";
      continue;
    }
    // ... nor verify_max_ambiguity, nor verify_min_overlap (those maps take today's default).
    if (p[0] == "verify_min_fitness" || p[0] == "verify_max_rmse" ||
        p[0] == "verify_max_ambiguity" || p[0] == "verify_min_overlap") {
      double* v = p[0] == "verify_min_fitness"     ? &s.verify_min_fitness
                  : p[0] == "verify_max_rmse"      ? &s.verify_max_rmse
                  : p[0] == "verify_max_ambiguity" ? &s.verify_max_ambiguity
                                                   : &s.verify_min_overlap;
      if (!absl::SimpleAtod(p[1], v) || !std::isfinite(*v)) {
        return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
      }
      continue;
    }
    bool ok = false;
    for (int i = 0; i < 4; ++i) {
      if (p[0] == names[i]) ok = absl::SimpleAtoi(p[1], ints[i]);
    }
    if (!ok) return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
  }
  return s;
}

}  // namespace hitpr::server
