#include "server/store.h"

#include <sqlite3.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <map>

#include "absl/strings/numbers.h"
#include "server/metrics.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/status.h"

namespace hitpr::server {

namespace {

// RAII prepared statement.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql) : db_(db) {
    rc_ = sqlite3_prepare_v2(db, sql, -1, &stmt_, nullptr);
  }
  ~Stmt() { sqlite3_finalize(stmt_); }
  absl::Status status() const {
    if (rc_ == SQLITE_OK) return absl::OkStatus();
    return absl::InternalError(absl::StrCat("sqlite prepare: ", sqlite3_errmsg(db_)));
  }
  sqlite3_stmt* get() { return stmt_; }
  void Bind(int i, const std::string& s) {
    sqlite3_bind_text(stmt_, i, s.data(), static_cast<int>(s.size()), SQLITE_TRANSIENT);
  }
  void Bind(int i, int64_t v) { sqlite3_bind_int64(stmt_, i, v); }
  void Bind(int i, double v) { sqlite3_bind_double(stmt_, i, v); }
  void BindBlob(int i, const void* p, std::size_t n) {
    sqlite3_bind_blob(stmt_, i, p, static_cast<int>(n), SQLITE_TRANSIENT);
  }
  void BindNull(int i) { sqlite3_bind_null(stmt_, i); }
  int Step() { return sqlite3_step(stmt_); }
  void Reset() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  std::string Text(int c) {
    const auto* p = sqlite3_column_text(stmt_, c);
    return p ? std::string(reinterpret_cast<const char*>(p), sqlite3_column_bytes(stmt_, c)) : "";
  }
  int64_t Int(int c) { return sqlite3_column_int64(stmt_, c); }
  double Double(int c) { return sqlite3_column_double(stmt_, c); }
  bool IsNull(int c) { return sqlite3_column_type(stmt_, c) == SQLITE_NULL; }
  std::string Blob(int c) {
    const void* p = sqlite3_column_blob(stmt_, c);
    return p ? std::string(static_cast<const char*>(p), sqlite3_column_bytes(stmt_, c)) : "";
  }

 private:
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
  int rc_;
};

absl::Status SqlError(sqlite3* db, absl::string_view what) {
  return absl::InternalError(absl::StrCat("store: ", what, ": ", sqlite3_errmsg(db)));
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

constexpr char kPlaceColumns[] =
    "id, map, session, timestamp, has_pose, px, py, pz, qw, qx, qy, qz, attributes, "
    "model_version, idem_key, content_hash";

PlaceRecord ReadPlace(Stmt& s, bool with_descriptor) {
  PlaceRecord p;
  p.id = static_cast<uint64_t>(s.Int(0));
  p.map = s.Text(1);
  p.session = s.Text(2);
  p.timestamp = s.Double(3);
  if (s.Int(4)) {
    PoseData pose;
    for (int a = 0; a < 3; ++a) pose.position[a] = s.Double(5 + a);
    for (int a = 0; a < 4; ++a) pose.orientation[a] = s.Double(8 + a);
    p.pose = pose;
  }
  p.attributes = DecodeAttributes(s.Blob(12));
  p.model_version = s.Text(13);
  p.idempotency_key = s.IsNull(14) ? "" : s.Text(14);
  p.content_hash = static_cast<uint64_t>(s.Int(15));
  if (with_descriptor) {
    std::string blob = s.Blob(16);
    p.descriptor.resize(blob.size() / sizeof(float));
    std::memcpy(p.descriptor.data(), blob.data(), p.descriptor.size() * sizeof(float));
  }
  return p;
}

// Steps `s` (binding id, map) for each id: on_row(&s, id) for a row, on_row(nullptr, id) when
// there is none; the first error stops.
template <typename OnRow>
absl::Status ForEachId(sqlite3* db, Stmt& s, const std::string& map, const std::vector<uint64_t>& ids,
                       const char* what, OnRow on_row) {
  HITPR_RETURN_IF_ERROR(s.status());
  for (uint64_t id : ids) {
    s.Reset();
    s.Bind(1, static_cast<int64_t>(id));
    s.Bind(2, map);
    const int rc = s.Step();
    if (rc == SQLITE_ROW) {
      HITPR_RETURN_IF_ERROR(on_row(&s, id));
    } else if (rc == SQLITE_DONE) {
      HITPR_RETURN_IF_ERROR(on_row(nullptr, id));
    } else {
      return SqlError(db, what);
    }
  }
  return absl::OkStatus();
}

}  // namespace

std::string EncodeSettings(const MapSettings& s) {
  return absl::StrCat("pipeline=", s.pipeline, ";index_type=", s.index_type, ";hnsw_m=", s.hnsw_m,
                      ";ivf_nlist=", s.ivf_nlist, ";ivf_nprobe=", s.ivf_nprobe,
                      ";pca_dim=", s.pca_dim, ";store_geometry=", s.store_geometry ? 1 : 0,
                      ";verify_min_fitness=", s.verify_min_fitness,
                      ";verify_max_rmse=", s.verify_max_rmse);
}

absl::StatusOr<MapSettings> DecodeSettings(const std::string& text) {
  MapSettings s;
  for (absl::string_view kv : absl::StrSplit(text, ';', absl::SkipEmpty())) {
    std::vector<std::string> p = absl::StrSplit(kv, absl::MaxSplits('=', 1));
    if (p.size() != 2) return absl::DataLossError(absl::StrCat("map settings '", text, "'"));
    int* ints[] = {&s.hnsw_m, &s.ivf_nlist, &s.ivf_nprobe, &s.pca_dim};
    const char* names[] = {"hnsw_m", "ivf_nlist", "ivf_nprobe", "pca_dim"};
    if (p[0] == "pipeline") {
      s.pipeline = p[1];
      continue;
    }
    if (p[0] == "index_type") {
      s.index_type = p[1];
      continue;
    }
    // Maps created before verification (issue 13) have none of the next three: defaults.
    if (p[0] == "store_geometry") {
      if (p[1] != "0" && p[1] != "1") {
        return absl::DataLossError(absl::StrCat("map settings '", text, "': bad '", kv, "'"));
      }
      s.store_geometry = p[1] == "1";
      continue;
    }
    if (p[0] == "verify_min_fitness" || p[0] == "verify_max_rmse") {
      double* v = p[0] == "verify_min_fitness" ? &s.verify_min_fitness : &s.verify_max_rmse;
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

absl::StatusOr<std::unique_ptr<Store>> Store::Create(const StoreOptions& options) {
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(options.path.c_str(), &db,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                      nullptr) != SQLITE_OK) {
    std::string msg = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return absl::FailedPreconditionError(absl::StrCat("store ", options.path, ": ", msg));
  }
  sqlite3_busy_timeout(db, 5000);
  std::unique_ptr<Store> store(new Store(db));
  // WAL + synchronous=FULL: every commit is fsynced before it returns.
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA journal_mode=WAL"));
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA synchronous=FULL"));
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA foreign_keys=ON"));
  HITPR_RETURN_IF_ERROR(store->Exec(
      "CREATE TABLE IF NOT EXISTS maps(name TEXT PRIMARY KEY, settings TEXT NOT NULL, "
      "created_at REAL NOT NULL)"));
  HITPR_RETURN_IF_ERROR(store->Exec(
      "CREATE TABLE IF NOT EXISTS places(id INTEGER PRIMARY KEY AUTOINCREMENT, "
      "map TEXT NOT NULL REFERENCES maps(name) ON DELETE CASCADE, session TEXT NOT NULL, "
      "timestamp REAL NOT NULL, has_pose INTEGER NOT NULL, px REAL, py REAL, pz REAL, qw REAL, "
      "qx REAL, qy REAL, qz REAL, attributes BLOB NOT NULL, model_version TEXT NOT NULL, "
      "idem_key TEXT, content_hash INTEGER NOT NULL, descriptor BLOB NOT NULL, geometry BLOB)"));
  // Stores from before verification (issue 13) have no geometry column: add it (NULL = none).
  HITPR_ASSIGN_OR_RETURN(bool has_geometry, store->HasColumn("places", "geometry"));
  if (!has_geometry) {
    HITPR_RETURN_IF_ERROR(store->Exec("ALTER TABLE places ADD COLUMN geometry BLOB"));
  }
  HITPR_RETURN_IF_ERROR(store->Exec(
      "CREATE UNIQUE INDEX IF NOT EXISTS places_idem ON places(map, idem_key) "
      "WHERE idem_key IS NOT NULL"));
  HITPR_RETURN_IF_ERROR(
      store->Exec("CREATE INDEX IF NOT EXISTS places_session ON places(map, session)"));
  return store;
}

Store::~Store() { sqlite3_close(db_); }

absl::Status Store::Exec(const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    std::string msg = err ? err : "unknown";
    sqlite3_free(err);
    return absl::InternalError(absl::StrCat("store: '", sql, "': ", msg));
  }
  return absl::OkStatus();
}

absl::Status Store::Commit() {
  const auto t0 = std::chrono::steady_clock::now();
  absl::Status s = Exec("COMMIT");
  Metrics::Global().ObserveCommit(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return s;
}

absl::Status Store::CreateMap(const MapRecord& map) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "INSERT INTO maps(name, settings, created_at) VALUES(?, ?, ?)");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map.name);
  s.Bind(2, EncodeSettings(map.settings));
  s.Bind(3, map.created_at);
  const int rc = s.Step();
  if (rc == SQLITE_CONSTRAINT) {
    return absl::AlreadyExistsError(absl::StrCat("map '", map.name, "' already exists"));
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "create map");
  return absl::OkStatus();
}

absl::StatusOr<std::vector<MapRecord>> Store::ListMaps() {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT name, settings, created_at FROM maps ORDER BY name");
  HITPR_RETURN_IF_ERROR(s.status());
  std::vector<MapRecord> out;
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    MapRecord m;
    m.name = s.Text(0);
    HITPR_ASSIGN_OR_RETURN(m.settings, DecodeSettings(s.Text(1)));
    m.created_at = s.Double(2);
    out.push_back(std::move(m));
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "list maps");
  return out;
}

absl::StatusOr<uint64_t> Store::DeleteMap(const std::string& name) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  Stmt del_places(db_, "DELETE FROM places WHERE map = ?");
  Stmt del_map(db_, "DELETE FROM maps WHERE name = ?");
  del_places.Bind(1, name);
  if (del_places.Step() != SQLITE_DONE) {
    Exec("ROLLBACK").IgnoreError();
    return SqlError(db_, "delete map places");
  }
  const uint64_t n = static_cast<uint64_t>(sqlite3_changes(db_));
  del_map.Bind(1, name);
  if (del_map.Step() != SQLITE_DONE) {
    Exec("ROLLBACK").IgnoreError();
    return SqlError(db_, "delete map");
  }
  if (sqlite3_changes(db_) == 0) {
    Exec("ROLLBACK").IgnoreError();
    return absl::NotFoundError(absl::StrCat("map '", name, "' does not exist"));
  }
  HITPR_RETURN_IF_ERROR(Commit());
  return n;
}

absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> Store::FindKey(
    const std::string& map, const std::string& key) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT id, content_hash FROM places WHERE map = ? AND idem_key = ?");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map);
  s.Bind(2, key);
  const int rc = s.Step();
  if (rc == SQLITE_ROW) {
    return std::optional<std::pair<uint64_t, uint64_t>>(
        std::make_pair(static_cast<uint64_t>(s.Int(0)), static_cast<uint64_t>(s.Int(1))));
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "find key");
  return std::optional<std::pair<uint64_t, uint64_t>>();
}

absl::StatusOr<std::vector<InsertResult>> Store::InsertPlaces(std::vector<PlaceRecord>& places) {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<InsertResult> results(places.size());
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  Stmt find(db_, "SELECT id, content_hash FROM places WHERE map = ? AND idem_key = ?");
  Stmt ins(db_,
           "INSERT INTO places(map, session, timestamp, has_pose, px, py, pz, qw, qx, qy, qz, "
           "attributes, model_version, idem_key, content_hash, descriptor, geometry) "
           "VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)");
  if (!find.status().ok() || !ins.status().ok()) {
    Exec("ROLLBACK").IgnoreError();
    return find.status().ok() ? ins.status() : find.status();
  }
  // Keys seen earlier in this same group count as existing.
  std::map<std::string, std::pair<uint64_t, uint64_t>> group_keys;
  for (std::size_t i = 0; i < places.size(); ++i) {
    PlaceRecord& p = places[i];
    if (!p.idempotency_key.empty()) {
      std::optional<std::pair<uint64_t, uint64_t>> existing;
      if (auto it = group_keys.find(p.idempotency_key); it != group_keys.end()) {
        existing = it->second;
      } else {
        find.Reset();
        find.Bind(1, p.map);
        find.Bind(2, p.idempotency_key);
        if (find.Step() == SQLITE_ROW) {
          existing = std::make_pair(static_cast<uint64_t>(find.Int(0)),
                                    static_cast<uint64_t>(find.Int(1)));
        }
      }
      if (existing) {
        if (existing->second == p.content_hash) {
          results[i] = {absl::OkStatus(), existing->first, true};
        } else {
          results[i].status = absl::InvalidArgumentError(absl::StrCat(
              "idempotency_key '", p.idempotency_key, "' was already used in map '", p.map,
              "' for a place with other content (place ", existing->first, ")"));
        }
        continue;
      }
    }
    ins.Reset();
    ins.Bind(1, p.map);
    ins.Bind(2, p.session);
    ins.Bind(3, p.timestamp);
    ins.Bind(4, static_cast<int64_t>(p.pose.has_value()));
    const PoseData pose = p.pose.value_or(PoseData{});
    for (int a = 0; a < 3; ++a) ins.Bind(5 + a, pose.position[a]);
    for (int a = 0; a < 4; ++a) ins.Bind(8 + a, pose.orientation[a]);
    const std::string attrs = EncodeAttributes(p.attributes);
    ins.BindBlob(12, attrs.data(), attrs.size());
    ins.Bind(13, p.model_version);
    if (p.idempotency_key.empty()) {
      ins.BindNull(14);
    } else {
      ins.Bind(14, p.idempotency_key);
    }
    ins.Bind(15, static_cast<int64_t>(p.content_hash));
    ins.BindBlob(16, p.descriptor.data(), p.descriptor.size() * sizeof(float));
    if (p.geometry.empty()) {
      ins.BindNull(17);
    } else {
      ins.BindBlob(17, p.geometry.data(), p.geometry.size());
    }
    if (ins.Step() != SQLITE_DONE) {
      absl::Status err = SqlError(db_, "insert place");
      Exec("ROLLBACK").IgnoreError();
      return err;
    }
    p.id = static_cast<uint64_t>(sqlite3_last_insert_rowid(db_));
    results[i] = {absl::OkStatus(), p.id, false};
    if (!p.idempotency_key.empty()) group_keys[p.idempotency_key] = {p.id, p.content_hash};
  }
  if (auto s = Commit(); !s.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return s;
  }
  return results;
}

absl::StatusOr<PlaceRecord> Store::GetPlace(const std::string& map, uint64_t id,
                                            bool with_descriptor, bool with_geometry) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns,
                           ", descriptor, geometry FROM places WHERE id = ? AND map = ?").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, static_cast<int64_t>(id));
  s.Bind(2, map);
  const int rc = s.Step();
  if (rc == SQLITE_ROW) {
    PlaceRecord p = ReadPlace(s, with_descriptor);
    if (with_geometry && !s.IsNull(17)) p.geometry = s.Blob(17);
    return p;
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "get place");
  return absl::NotFoundError(absl::StrCat("place ", id, " does not exist in map '", map, "'"));
}

absl::StatusOr<std::vector<std::string>> Store::GetGeometries(const std::string& map,
                                                             const std::vector<uint64_t>& ids) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT geometry FROM places WHERE id = ? AND map = ?");
  std::vector<std::string> out;
  out.reserve(ids.size());
  HITPR_RETURN_IF_ERROR(ForEachId(db_, s, map, ids, "get geometries", [&](Stmt* row, uint64_t) {
    // No row: deleted since the search, nothing to verify against.
    out.push_back(row && !row->IsNull(0) ? row->Blob(0) : std::string());
    return absl::OkStatus();
  }));
  return out;
}


absl::StatusOr<bool> Store::HasColumn(const char* table, const char* column) {
  Stmt s(db_, absl::StrCat("PRAGMA table_info(", table, ")").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    if (s.Text(1) == column) return true;
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "table info");
  return false;
}

absl::StatusOr<std::vector<PlaceRecord>> Store::GetPlaces(const std::string& map,
                                                          const std::vector<uint64_t>& ids) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns, " FROM places WHERE id = ? AND map = ?").c_str());
  std::vector<PlaceRecord> out;
  out.reserve(ids.size());
  HITPR_RETURN_IF_ERROR(ForEachId(db_, s, map, ids, "get places", [&](Stmt* row, uint64_t id) {
    if (!row) return absl::NotFoundError(absl::StrCat("place ", id, " does not exist in map '", map, "'"));
    out.push_back(ReadPlace(*row, false));
    return absl::OkStatus();
  }));
  return out;
}

absl::StatusOr<std::vector<uint64_t>> Store::DeletePlaces(const std::string& map,
                                                          const std::vector<uint64_t>& ids,
                                                          const std::string& session) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  std::vector<uint64_t> deleted;
  Stmt del(db_, "DELETE FROM places WHERE id = ? AND map = ?");
  for (uint64_t id : ids) {
    del.Reset();
    del.Bind(1, static_cast<int64_t>(id));
    del.Bind(2, map);
    if (del.Step() != SQLITE_DONE) {
      Exec("ROLLBACK").IgnoreError();
      return SqlError(db_, "delete place");
    }
    if (sqlite3_changes(db_) > 0) deleted.push_back(id);
  }
  if (!session.empty()) {
    Stmt sel(db_, "SELECT id FROM places WHERE map = ? AND session = ?");
    sel.Bind(1, map);
    sel.Bind(2, session);
    while (sel.Step() == SQLITE_ROW) deleted.push_back(static_cast<uint64_t>(sel.Int(0)));
    Stmt dels(db_, "DELETE FROM places WHERE map = ? AND session = ?");
    dels.Bind(1, map);
    dels.Bind(2, session);
    if (dels.Step() != SQLITE_DONE) {
      Exec("ROLLBACK").IgnoreError();
      return SqlError(db_, "delete session");
    }
  }
  HITPR_RETURN_IF_ERROR(Commit());
  return deleted;
}

absl::Status Store::ForEachPlace(const std::string& map,
                                 const std::function<void(const PlaceRecord&)>& fn) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns, ", descriptor FROM places WHERE map = ? ORDER BY id").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map);
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) fn(ReadPlace(s, true));
  if (rc != SQLITE_DONE) return SqlError(db_, "scan places");
  return absl::OkStatus();
}

absl::StatusOr<uint64_t> Store::CountPlaces(const std::string& map) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT COUNT(*) FROM places WHERE map = ?");
  s.Bind(1, map);
  if (s.Step() != SQLITE_ROW) return SqlError(db_, "count");
  return static_cast<uint64_t>(s.Int(0));
}

}  // namespace hitpr::server
