#include "server/store_sqlite.h"

#include <sqlite3.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/status.h"
#include "server/metrics.h"
#include "spdlog/spdlog.h"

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
    return absl::InternalError(absl::StrCat("store: sqlite prepare: ", sqlite3_errmsg(db_)));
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

// The code of a failed SQLite call (STYLE.md): an I/O failure, a full disk or a busy
// database is not INTERNAL; only what should never happen is.
absl::Status SqliteStatus(sqlite3* db, const std::string& text) {
  switch (sqlite3_errcode(db) & 0xff) {
    case SQLITE_FULL:
      return absl::ResourceExhaustedError(absl::StrCat(text, " (disk full)"));
    case SQLITE_NOMEM:
      return absl::ResourceExhaustedError(absl::StrCat(text, " (out of memory)"));
    case SQLITE_IOERR:
    case SQLITE_CANTOPEN:
      return absl::UnavailableError(absl::StrCat(text, " (is the disk full or gone?)"));
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      return absl::UnavailableError(absl::StrCat(text, " (the database is busy; retry)"));
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return absl::DataLossError(text);
    default:
      return absl::InternalError(text);
  }
}

absl::Status SqlError(sqlite3* db, absl::string_view what) {
  return SqliteStatus(db, absl::StrCat("store: ", what, ": ", sqlite3_errmsg(db)));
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
absl::Status ForEachId(sqlite3* db, Stmt& s, const std::string& map,
                       const std::vector<uint64_t>& ids, const char* what, OnRow on_row) {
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

}  // namespace hitpr::server

namespace hitpr::server {

namespace {

// Schema version 2 (docs/lifecycle.md): place ids are unique per map (so a restored map keeps
// its ids next to any other map), fresh ids come from meta.next_place_id and are never reused,
// tables are STRICT (a value of the wrong type is refused, also from a restored snapshot).
// `db` names the schema ("main", or an attached snapshot).
std::string SchemaSql(absl::string_view db) {
  return absl::StrCat(
      "CREATE TABLE IF NOT EXISTS ", db,
      ".maps(name TEXT PRIMARY KEY, settings TEXT NOT NULL, "
      "created_at REAL NOT NULL) STRICT;"
      "CREATE TABLE IF NOT EXISTS ",
      db,
      ".places(pk INTEGER PRIMARY KEY, "
      "map TEXT NOT NULL REFERENCES maps(name) ON DELETE CASCADE, id INTEGER NOT NULL, "
      "session TEXT NOT NULL, timestamp REAL NOT NULL, has_pose INTEGER NOT NULL, px REAL, "
      "py REAL, pz REAL, qw REAL, qx REAL, qy REAL, qz REAL, attributes BLOB NOT NULL, "
      "model_version TEXT NOT NULL, idem_key TEXT, content_hash INTEGER NOT NULL, "
      "descriptor BLOB NOT NULL, geometry BLOB, UNIQUE(map, id)) STRICT;"
      "CREATE TABLE IF NOT EXISTS ",
      db,
      ".meta(key TEXT PRIMARY KEY, value TEXT NOT NULL) STRICT;"
      "CREATE UNIQUE INDEX IF NOT EXISTS ",
      db,
      ".places_idem ON places(map, idem_key) "
      "WHERE idem_key IS NOT NULL;"
      "CREATE INDEX IF NOT EXISTS ",
      db,
      ".places_session ON places(map, session);"
      // Schema 3: each place's model source (pointcloud/geometry.h, HPM1), for re-embedding.
      "CREATE TABLE IF NOT EXISTS ",
      db,
      ".sources(map TEXT NOT NULL, id INTEGER NOT NULL, data BLOB NOT NULL, "
      "PRIMARY KEY(map, id), FOREIGN KEY(map, id) REFERENCES places(map, id) ON DELETE CASCADE) "
      "STRICT, WITHOUT ROWID;");
}

// This server's own bookkeeping, never in a snapshot: background jobs, and the descriptors a
// re-embedding job has computed so far (one map at a time, replaced in one transaction).
constexpr char kJobsSql[] =
    "CREATE TABLE IF NOT EXISTS main.jobs(id INTEGER PRIMARY KEY, kind TEXT NOT NULL, "
    "map TEXT NOT NULL, model_version TEXT NOT NULL, state TEXT NOT NULL, done INTEGER NOT NULL, "
    "total INTEGER NOT NULL, created_at REAL NOT NULL, finished_at REAL NOT NULL, "
    "error TEXT NOT NULL, place_views INTEGER NOT NULL DEFAULT -1) STRICT;"
    "CREATE TABLE IF NOT EXISTS main.staged(map TEXT NOT NULL, id INTEGER NOT NULL, "
    "job INTEGER NOT NULL, descriptor BLOB NOT NULL, PRIMARY KEY(map, id), "
    "FOREIGN KEY(map, id) REFERENCES places(map, id) ON DELETE CASCADE) STRICT, WITHOUT ROWID;";

constexpr char kSchemaVersion[] = "3";

// Every column of a place row but the internal pk, in table order.
constexpr char kPlaceRowColumns[] =
    "map, id, session, timestamp, has_pose, px, py, pz, qw, qx, qy, qz, attributes, "
    "model_version, idem_key, content_hash, descriptor, geometry";

}  // namespace

absl::StatusOr<std::unique_ptr<SqliteStore>> SqliteStore::Open(const StoreOptions& options) {
  sqlite3* db = nullptr;
  // URI names are enabled for ATTACH 'file:...?mode=ro' (restoring a snapshot read-only).
  if (sqlite3_open_v2(
          options.path.c_str(), &db,
          SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX | SQLITE_OPEN_URI,
          nullptr) != SQLITE_OK) {
    std::string msg = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    return absl::FailedPreconditionError(absl::StrCat("store ", options.path, ": ", msg));
  }
  sqlite3_busy_timeout(db, 5000);
  std::unique_ptr<SqliteStore> store(new SqliteStore(db, options.path));
  // A new file reclaims the pages of deleted places (PRAGMA incremental_vacuum after deletes);
  // this only takes before the first table exists.
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA auto_vacuum=INCREMENTAL"));
  // WAL + synchronous=FULL: every commit is fsynced before it returns.
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA journal_mode=WAL"));
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA synchronous=FULL"));
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA foreign_keys=ON"));
  HITPR_RETURN_IF_ERROR(store->Exec("PRAGMA trusted_schema=OFF"));
  HITPR_RETURN_IF_ERROR(store->Migrate());
  return store;
}

absl::Status SqliteStore::Migrate() {
  HITPR_ASSIGN_OR_RETURN(bool has_places, HasTable("main", "places"));
  HITPR_ASSIGN_OR_RETURN(bool has_pk, HasColumn("places", "pk"));
  if (has_places && !has_pk) {
    // Schema 1 (before snapshots): ids were the table's AUTOINCREMENT rowid, global
    // across maps. Copy the rows into the schema-2 table in one transaction; the next fresh id
    // continues after the largest id ever given out, so no id is reused.
    HITPR_ASSIGN_OR_RETURN(bool has_geometry, HasColumn("places", "geometry"));
    spdlog::info("store {}: migrating schema 1 to 2 (per-map place ids)", path_);
    HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
    absl::Status s = Exec("ALTER TABLE places RENAME TO places_v1");
    if (s.ok()) s = Exec("DROP INDEX IF EXISTS places_idem");
    if (s.ok()) s = Exec("DROP INDEX IF EXISTS places_session");
    if (s.ok()) s = Exec("ALTER TABLE maps RENAME TO maps_v1");
    if (s.ok()) s = Exec(SchemaSql("main").c_str());
    if (s.ok()) s = Exec("INSERT INTO maps SELECT name, settings, created_at FROM maps_v1");
    if (s.ok()) {
      s = Exec(absl::StrCat("INSERT INTO places(", kPlaceRowColumns,
                            ") SELECT map, id, session, "
                            "timestamp, has_pose, px, py, pz, qw, qx, qy, qz, attributes, "
                            "model_version, idem_key, content_hash, descriptor, ",
                            has_geometry ? "geometry" : "NULL", " FROM places_v1")
                   .c_str());
    }
    if (s.ok()) {
      s = Exec(
          "INSERT INTO meta VALUES('next_place_id', CAST(1 + MAX("
          "COALESCE((SELECT seq FROM sqlite_sequence WHERE name = 'places_v1'), 0), "
          "COALESCE((SELECT MAX(id) FROM places_v1), 0)) AS TEXT))");
    }
    if (s.ok()) s = Exec("DROP TABLE places_v1");
    if (s.ok()) s = Exec("DROP TABLE maps_v1");
    if (s.ok()) s = Exec(kJobsSql);
    if (s.ok())
      s = Exec(absl::StrCat("INSERT INTO meta VALUES('schema_version', '", kSchemaVersion, "')")
                   .c_str());
    if (s.ok()) s = Commit();
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return s;
    }
    // Rewrite the file once, which also switches it to incremental auto-vacuum.
    HITPR_RETURN_IF_ERROR(Exec("VACUUM"));
    return absl::OkStatus();
  }
  {
    Stmt v(db_, "SELECT value FROM meta WHERE key = 'schema_version'");
    if (has_places && v.status().ok() && v.Step() == SQLITE_ROW && v.Text(0) != "2" &&
        v.Text(0) != kSchemaVersion) {
      return absl::FailedPreconditionError(
          absl::StrCat("store ", path_, ": schema version ", v.Text(0),
                       " is newer than this server understands (", kSchemaVersion,
                       "); use a newer hitpr-server"));
    }
  }
  // Schema 2 to 3 only adds tables (model sources, jobs): no row is copied.
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  absl::Status s = Exec(SchemaSql("main").c_str());
  if (s.ok()) s = Exec(kJobsSql);
  if (s.ok()) {
    // A jobs table from before re-embedding could set place views gains that column.
    Stmt c(db_, "SELECT 1 FROM pragma_table_info('jobs') WHERE name = 'place_views'");
    s = c.status();
    if (s.ok()) {
      const int rc = c.Step();
      if (rc == SQLITE_DONE) {
        s = Exec("ALTER TABLE jobs ADD COLUMN place_views INTEGER NOT NULL DEFAULT -1");
      } else if (rc != SQLITE_ROW) {
        s = SqlError(db_, "jobs table columns");
      }
    }
  }
  if (s.ok()) s = Exec("INSERT OR IGNORE INTO meta VALUES('next_place_id', '1')");
  if (s.ok()) {
    s = Exec(
        absl::StrCat("INSERT OR REPLACE INTO meta VALUES('schema_version', '", kSchemaVersion, "')")
            .c_str());
  }
  if (s.ok()) s = Commit();
  if (!s.ok()) Exec("ROLLBACK").IgnoreError();
  return s;
}

SqliteStore::~SqliteStore() { sqlite3_close(db_); }

absl::Status SqliteStore::Exec(const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    std::string msg = err ? err : "unknown";
    sqlite3_free(err);
    return SqliteStatus(db_, absl::StrCat("store: '", sql, "': ", msg));
  }
  return absl::OkStatus();
}

absl::Status SqliteStore::Commit() {
  const auto t0 = std::chrono::steady_clock::now();
  absl::Status s = Exec("COMMIT");
  Metrics::Global().ObserveCommit(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return s;
}

absl::StatusOr<uint64_t> SqliteStore::CreateMap(const MapRecord& map) {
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
  return uint64_t{0};
}

absl::StatusOr<std::vector<MapRecord>> SqliteStore::ListMaps() {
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

absl::StatusOr<uint64_t> SqliteStore::DeleteMap(const std::string& name, uint64_t* sequence) {
  if (sequence) *sequence = 0;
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
  ReclaimSpace();
  return n;
}

absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> SqliteStore::FindKey(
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

absl::StatusOr<std::vector<InsertResult>> SqliteStore::InsertPlaces(
    std::vector<PlaceRecord>& places, uint64_t* sequence) {
  if (sequence) *sequence = 0;
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<InsertResult> results(places.size());
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  Stmt find(db_, "SELECT id, content_hash FROM places WHERE map = ? AND idem_key = ?");
  Stmt ins(db_, absl::StrCat("INSERT INTO places(", kPlaceRowColumns,
                             ") VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)")
                    .c_str());
  Stmt src(db_, "INSERT INTO sources(map, id, data) VALUES(?, ?, ?)");
  if (!find.status().ok() || !ins.status().ok() || !src.status().ok()) {
    Exec("ROLLBACK").IgnoreError();
    return !find.status().ok() ? find.status() : !ins.status().ok() ? ins.status() : src.status();
  }
  auto next_id = NextPlaceId();
  if (!next_id.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return next_id.status();
  }
  uint64_t next = *next_id;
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
        results[i] = KeyAlreadyUsed(p, *existing);
        continue;
      }
    }
    ins.Reset();
    ins.Bind(1, p.map);
    ins.Bind(2, static_cast<int64_t>(next));
    ins.Bind(3, p.session);
    ins.Bind(4, p.timestamp);
    ins.Bind(5, static_cast<int64_t>(p.pose.has_value()));
    const PoseData pose = p.pose.value_or(PoseData{});
    for (int a = 0; a < 3; ++a) ins.Bind(6 + a, pose.position[a]);
    for (int a = 0; a < 4; ++a) ins.Bind(9 + a, pose.orientation[a]);
    const std::string attrs = EncodeAttributes(p.attributes);
    ins.BindBlob(13, attrs.data(), attrs.size());
    ins.Bind(14, p.model_version);
    if (p.idempotency_key.empty()) {
      ins.BindNull(15);
    } else {
      ins.Bind(15, p.idempotency_key);
    }
    ins.Bind(16, static_cast<int64_t>(p.content_hash));
    ins.BindBlob(17, p.descriptor.data(), p.descriptor.size() * sizeof(float));
    if (p.geometry.empty()) {
      ins.BindNull(18);
    } else {
      ins.BindBlob(18, p.geometry.data(), p.geometry.size());
    }
    if (ins.Step() != SQLITE_DONE) {
      absl::Status err = SqlError(db_, "insert place");
      Exec("ROLLBACK").IgnoreError();
      return err;
    }
    if (!p.source.empty()) {
      src.Reset();
      src.Bind(1, p.map);
      src.Bind(2, static_cast<int64_t>(next));
      src.BindBlob(3, p.source.data(), p.source.size());
      if (src.Step() != SQLITE_DONE) {
        absl::Status err = SqlError(db_, "insert model source");
        Exec("ROLLBACK").IgnoreError();
        return err;
      }
    }
    p.id = next++;
    results[i] = {absl::OkStatus(), p.id, false};
    if (!p.idempotency_key.empty()) group_keys[p.idempotency_key] = {p.id, p.content_hash};
  }
  absl::Status done = SetNextPlaceId(next);
  if (done.ok()) done = Commit();
  if (!done.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return done;
  }
  return results;
}

absl::StatusOr<PlaceRecord> SqliteStore::GetPlace(const std::string& map, uint64_t id,
                                                  bool with_descriptor, bool with_geometry) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns,
                           ", descriptor, geometry FROM places WHERE id = ? AND map = ?")
                  .c_str());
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

absl::StatusOr<std::vector<std::string>> SqliteStore::GetGeometries(
    const std::string& map, const std::vector<uint64_t>& ids) {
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

absl::StatusOr<bool> SqliteStore::HasColumn(const char* table, const char* column) {
  Stmt s(db_, absl::StrCat("PRAGMA table_info(", table, ")").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    if (s.Text(1) == column) return true;
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "table info");
  return false;
}

absl::StatusOr<bool> SqliteStore::HasTable(const char* schema, const char* table) {
  Stmt s(db_,
         absl::StrCat("SELECT 1 FROM ", schema, ".sqlite_master WHERE type = 'table' AND name = ?")
             .c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, std::string(table));
  const int rc = s.Step();
  if (rc != SQLITE_ROW && rc != SQLITE_DONE) return SqlError(db_, "schema");
  return rc == SQLITE_ROW;
}

absl::StatusOr<uint64_t> SqliteStore::NextPlaceId() {
  Stmt s(db_, "SELECT CAST(value AS INTEGER) FROM meta WHERE key = 'next_place_id'");
  HITPR_RETURN_IF_ERROR(s.status());
  if (s.Step() != SQLITE_ROW || s.Int(0) < 1) {
    return absl::DataLossError(absl::StrCat("store ", path_, ": meta.next_place_id is missing"));
  }
  return static_cast<uint64_t>(s.Int(0));
}

absl::Status SqliteStore::SetNextPlaceId(uint64_t next) {
  Stmt s(db_, "UPDATE meta SET value = ? WHERE key = 'next_place_id'");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, absl::StrCat(next));
  if (s.Step() != SQLITE_DONE) return SqlError(db_, "next place id");
  return absl::OkStatus();
}

absl::StatusOr<std::vector<PlaceRecord>> SqliteStore::GetPlaces(const std::string& map,
                                                                const std::vector<uint64_t>& ids) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_,
         absl::StrCat("SELECT ", kPlaceColumns, " FROM places WHERE id = ? AND map = ?").c_str());
  std::vector<PlaceRecord> out;
  out.reserve(ids.size());
  HITPR_RETURN_IF_ERROR(ForEachId(db_, s, map, ids, "get places", [&](Stmt* row, uint64_t id) {
    if (!row)
      return absl::NotFoundError(absl::StrCat("place ", id, " does not exist in map '", map, "'"));
    out.push_back(ReadPlace(*row, false));
    return absl::OkStatus();
  }));
  return out;
}

absl::StatusOr<std::vector<uint64_t>> SqliteStore::DeletePlaces(const std::string& map,
                                                                const std::vector<uint64_t>& ids,
                                                                const std::string& session,
                                                                uint64_t* sequence) {
  if (sequence) *sequence = 0;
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
  if (!deleted.empty()) ReclaimSpace();
  return deleted;
}

absl::Status SqliteStore::ForEachPlace(const std::string& map,
                                       const std::function<void(const PlaceRecord&)>& fn) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns,
                           ", descriptor FROM places WHERE map = ? ORDER BY id")
                  .c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map);
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) fn(ReadPlace(s, true));
  if (rc != SQLITE_DONE) return SqlError(db_, "scan places");
  return absl::OkStatus();
}

absl::StatusOr<std::vector<PlaceRecord>> SqliteStore::ListPlaces(const std::string& map,
                                                                 uint64_t after_id, int limit,
                                                                 bool with_geometry,
                                                                 bool with_source) {
  std::lock_guard<std::mutex> lock(mu_);
  // Blobs not asked for are not selected, so their overflow pages are not read.
  Stmt s(db_, absl::StrCat("SELECT ", kPlaceColumns, ", descriptor, ",
                           with_geometry ? "geometry" : "NULL", ", ",
                           with_source ? "(SELECT data FROM sources WHERE sources.map = "
                                         "places.map AND sources.id = places.id)"
                                       : "NULL",
                           " FROM places WHERE map = ? AND id > ? ORDER BY id LIMIT ?")
                  .c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map);
  s.Bind(2, static_cast<int64_t>(std::min<uint64_t>(after_id, INT64_MAX)));
  s.Bind(3, static_cast<int64_t>(limit));
  std::vector<PlaceRecord> out;
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    out.push_back(ReadPlace(s, true));
    if (with_geometry && !s.IsNull(17)) out.back().geometry = s.Blob(17);
    if (with_source && !s.IsNull(18)) out.back().source = s.Blob(18);
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "list places");
  return out;
}

absl::StatusOr<uint64_t> SqliteStore::CountPlaces(const std::string& map) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT COUNT(*) FROM places WHERE map = ?");
  s.Bind(1, map);
  if (s.Step() != SQLITE_ROW) return SqlError(db_, "count");
  return static_cast<uint64_t>(s.Int(0));
}

}  // namespace hitpr::server

// --- Snapshots (docs/lifecycle.md) -----------------------------------------------------------

namespace hitpr::server {
namespace {

absl::Status ExecOn(sqlite3* db, const std::string& sql, absl::string_view what) {
  char* err = nullptr;
  if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err) == SQLITE_OK) return absl::OkStatus();
  const std::string msg = err ? err : sqlite3_errmsg(db);
  sqlite3_free(err);
  const int code = sqlite3_errcode(db) & 0xff;
  const std::string text = absl::StrCat(what, ": ", msg);
  // A snapshot's rows that break a constraint or a column type are bad input.
  if (code == SQLITE_CONSTRAINT || code == SQLITE_MISMATCH) return absl::InvalidArgumentError(text);
  return SqliteStatus(db, text);
}

struct Connection {
  sqlite3* db = nullptr;
  ~Connection() { sqlite3_close(db); }
};

absl::Status OpenConnection(const std::string& path, int flags, Connection& c) {
  if (sqlite3_open_v2(path.c_str(), &c.db, flags | SQLITE_OPEN_FULLMUTEX, nullptr) != SQLITE_OK) {
    return absl::UnavailableError(
        absl::StrCat(path, ": ", c.db ? sqlite3_errmsg(c.db) : "out of memory"));
  }
  sqlite3_busy_timeout(c.db, 5000);
  return ExecOn(c.db, "PRAGMA trusted_schema=OFF", path);
}

std::string SqlQuote(const std::string& s) {
  char* q = sqlite3_mprintf("%Q", s.c_str());
  std::string out = q ? q : "''";
  sqlite3_free(q);
  return out;
}

// Reads the maps, place counts and model versions of schema `db` on connection `c`.
absl::StatusOr<SnapshotContents> ReadContents(sqlite3* c, const std::string& db) {
  SnapshotContents out;
  {
    Stmt s(
        c,
        absl::StrCat("SELECT name, settings, created_at FROM ", db, ".maps ORDER BY name").c_str());
    HITPR_RETURN_IF_ERROR(s.status());
    int rc;
    while ((rc = s.Step()) == SQLITE_ROW) {
      SnapshotContents::Map m;
      m.record.name = s.Text(0);
      auto settings = DecodeSettings(s.Text(1));
      if (!settings.ok()) {
        return absl::DataLossError(
            absl::StrCat("map '", m.record.name, "': ", settings.status().message()));
      }
      m.record.settings = *settings;
      m.record.created_at = s.Double(2);
      out.maps.push_back(std::move(m));
    }
    if (rc != SQLITE_DONE) return SqlError(c, "snapshot maps");
  }
  for (auto& m : out.maps) {
    Stmt s(c, absl::StrCat("SELECT COUNT(*) FROM ", db, ".places WHERE map = ?").c_str());
    HITPR_RETURN_IF_ERROR(s.status());
    s.Bind(1, m.record.name);
    if (s.Step() != SQLITE_ROW) return SqlError(c, "snapshot counts");
    m.places = static_cast<uint64_t>(s.Int(0));
    out.places += m.places;
  }
  Stmt v(c, absl::StrCat("SELECT DISTINCT model_version FROM ", db, ".places ORDER BY 1").c_str());
  HITPR_RETURN_IF_ERROR(v.status());
  while (v.Step() == SQLITE_ROW) out.model_versions.push_back(v.Text(0));
  Stmt schema(c,
              absl::StrCat("SELECT value FROM ", db, ".meta WHERE key = 'schema_version'").c_str());
  HITPR_RETURN_IF_ERROR(schema.status());
  // WriteSnapshot copies the store's meta, schema_version included, and InspectSnapshot
  // refuses a snapshot without it: the row is always there; the store's own is the fallback.
  out.schema_version = schema.Step() == SQLITE_ROW ? schema.Text(0) : std::string(kSchemaVersion);
  return out;
}

}  // namespace

absl::StatusOr<SnapshotContents> SqliteStore::WriteSnapshot(const std::string& out,
                                                            const std::string& map) {
  std::error_code ec;
  std::filesystem::remove(out, ec);
  // A connection of its own: its read transaction is a consistent view of the store (WAL)
  // while this connection's writers (ingest, deletes) go on.
  Connection c;
  HITPR_RETURN_IF_ERROR(OpenConnection(path_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, c));
  const std::string what = absl::StrCat("snapshot ", out);
  HITPR_RETURN_IF_ERROR(ExecOn(c.db, absl::StrCat("ATTACH ", SqlQuote(out), " AS snap"), what));
  // The copy is a temporary file until it is sealed (fsynced there): no journal needed.
  HITPR_RETURN_IF_ERROR(
      ExecOn(c.db, "PRAGMA snap.journal_mode=OFF; PRAGMA snap.synchronous=OFF", what));
  HITPR_RETURN_IF_ERROR(ExecOn(c.db, SchemaSql("snap"), what));
  HITPR_RETURN_IF_ERROR(ExecOn(c.db, "BEGIN", what));
  const std::string where_map = map.empty() ? "" : absl::StrCat(" WHERE name = ", SqlQuote(map));
  const std::string where_place = map.empty() ? "" : absl::StrCat(" WHERE map = ", SqlQuote(map));
  absl::Status s =
      ExecOn(c.db,
             absl::StrCat("INSERT INTO snap.maps SELECT name, settings, created_at FROM main.maps",
                          where_map),
             what);
  if (s.ok()) {
    s = ExecOn(
        c.db,
        absl::StrCat("INSERT INTO snap.places(", kPlaceRowColumns, ") SELECT ", kPlaceRowColumns,
                     " FROM main.places", where_place, " ORDER BY map, id"),
        what);
  }
  if (s.ok()) {
    s = ExecOn(c.db,
               absl::StrCat("INSERT INTO snap.sources SELECT map, id, data FROM main.sources",
                            where_place, " ORDER BY map, id"),
               what);
  }
  if (s.ok()) s = ExecOn(c.db, "INSERT INTO snap.meta SELECT key, value FROM main.meta", what);
  absl::StatusOr<SnapshotContents> contents = SnapshotContents{};
  if (s.ok()) contents = ReadContents(c.db, "snap");
  if (s.ok() && contents.ok() && !map.empty() && contents->maps.empty()) {
    s = absl::NotFoundError(absl::StrCat("map '", map, "' does not exist"));
  }
  if (s.ok() && contents.ok()) s = ExecOn(c.db, "COMMIT", what);
  if (!s.ok() || !contents.ok()) {
    ExecOn(c.db, "ROLLBACK", what).IgnoreError();
    ExecOn(c.db, "DETACH snap", what).IgnoreError();
    std::filesystem::remove(out, ec);
    return s.ok() ? contents.status() : s;
  }
  HITPR_RETURN_IF_ERROR(ExecOn(c.db, "DETACH snap", what));
  return contents;
}

absl::StatusOr<SnapshotContents> InspectSnapshot(const std::string& path, int descriptor_dim) {
  Connection c;
  HITPR_RETURN_IF_ERROR(OpenConnection(path, SQLITE_OPEN_READONLY, c));
  const std::string what = absl::StrCat("snapshot database ", path);
  Stmt check(c.db, "PRAGMA quick_check");
  if (!check.status().ok() || check.Step() != SQLITE_ROW || check.Text(0) != "ok") {
    return absl::DataLossError(
        absl::StrCat(what, " fails SQLite's integrity check: ",
                     check.status().ok() ? check.Text(0) : sqlite3_errmsg(c.db)));
  }
  // The tables must be the schema's tables themselves (not views or other shapes): maps,
  // places and meta as in both versions, then (schema 3) the model sources.
  auto check_table = [&](const char* table, absl::string_view schema) -> absl::Status {
    Stmt t(c.db, "SELECT sql FROM sqlite_master WHERE type = 'table' AND name = ?");
    HITPR_RETURN_IF_ERROR(t.status());
    t.Bind(1, std::string(table));
    if (t.Step() != SQLITE_ROW) {
      return absl::DataLossError(
          absl::StrCat(what, " has no table '", table, "'; expected hitpr schema ", schema));
    }
    const std::string expected = [&] {
      // The expected CREATE statement, as SQLite keeps it (without IF NOT EXISTS and schema).
      for (absl::string_view stmt : absl::StrSplit(SchemaSql("main"), ';')) {
        const std::string head = absl::StrCat("CREATE TABLE IF NOT EXISTS main.", table, "(");
        if (absl::StartsWith(stmt, head)) {
          return absl::StrCat("CREATE TABLE ", table, "(", stmt.substr(head.size()));
        }
      }
      return std::string();
    }();
    if (t.Text(0) != expected) {
      return absl::DataLossError(absl::StrCat(what, ": table '", table, "' is not hitpr schema ",
                                              schema, " (", t.Text(0), ")"));
    }
    return absl::OkStatus();
  };
  for (const char* table : {"maps", "places", "meta"})
    HITPR_RETURN_IF_ERROR(check_table(table, absl::StrCat("2 or ", kSchemaVersion)));
  std::string version;
  {
    Stmt v(c.db, "SELECT value FROM meta WHERE key = 'schema_version'");
    HITPR_RETURN_IF_ERROR(v.status());
    if (v.Step() == SQLITE_ROW) version = v.Text(0);
  }
  if (version != "2" && version != kSchemaVersion) {
    return absl::FailedPreconditionError(absl::StrCat(what, ": schema version '", version,
                                                      "'; this server restores versions 2 and ",
                                                      kSchemaVersion));
  }
  if (version != "2") HITPR_RETURN_IF_ERROR(check_table("sources", version));
  if (version != "2") {
    Stmt orphan(c.db,
                "SELECT map, id FROM sources WHERE length(data) < 12 OR NOT EXISTS (SELECT 1 FROM "
                "places p WHERE p.map = sources.map AND p.id = sources.id) LIMIT 1");
    HITPR_RETURN_IF_ERROR(orphan.status());
    if (const int rc = orphan.Step(); rc == SQLITE_ROW) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": the model source of place ",
                                                     orphan.Int(1), " of map '", orphan.Text(0),
                                                     "' is invalid (too short, or no such place)"));
    } else if (rc != SQLITE_DONE) {
      return SqlError(c.db, "snapshot sources");
    }
  }
  // Every row must be one this store could have written.
  Stmt bad(c.db,
           "SELECT id, map FROM places WHERE id < 1 OR (?1 > 0 AND length(descriptor) != ?1) OR "
           "length(descriptor) = 0 OR length(descriptor) % 4 != 0 OR length(descriptor) > 65536 "
           "OR map NOT IN (SELECT name FROM maps) OR has_pose NOT IN (0, 1) LIMIT 1");
  HITPR_RETURN_IF_ERROR(bad.status());
  bad.Bind(1, static_cast<int64_t>(descriptor_dim) * 4);
  if (const int rc = bad.Step(); rc == SQLITE_ROW) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": place ", bad.Int(0), " of map '", bad.Text(1),
                     "' is invalid (its descriptor is not ",
                     descriptor_dim > 0 ? absl::StrCat(descriptor_dim) : std::string("1..16384"),
                     " float32 values, its map is missing, or its id is not positive)"));
  } else if (rc != SQLITE_DONE) {
    return SqlError(c.db, "snapshot places");
  }
  // One map's descriptors of one model all have that model's length: a row a few bytes short
  // (its checksum recomputed to match) would otherwise restore and never be found.
  Stmt uneven(c.db,
              "SELECT map, model_version, MIN(length(descriptor)), MAX(length(descriptor)) FROM "
              "places GROUP BY map, model_version HAVING MIN(length(descriptor)) != "
              "MAX(length(descriptor)) LIMIT 1");
  HITPR_RETURN_IF_ERROR(uneven.status());
  if (const int rc = uneven.Step(); rc == SQLITE_ROW) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": map '", uneven.Text(0), "' holds descriptors of model '",
                     uneven.Text(1), "' of different lengths (", uneven.Int(2) / 4, " to ",
                     uneven.Int(3) / 4, " float32 values); expected one length per map and model"));
  } else if (rc != SQLITE_DONE) {
    return SqlError(c.db, "snapshot descriptor lengths");
  }
  return ReadContents(c.db, "main");
}

absl::Status SqliteStore::RestoreSnapshot(const std::string& path,
                                          const std::vector<std::string>& maps, bool replace) {
  std::lock_guard<std::mutex> lock(mu_);
  const std::string what = absl::StrCat("restore from ", path);
  HITPR_RETURN_IF_ERROR(ExecOn(
      db_, absl::StrCat("ATTACH ", SqlQuote(absl::StrCat("file:", path, "?mode=ro")), " AS snap"),
      what));
  absl::Status s = ExecOn(db_, "BEGIN IMMEDIATE", what);
  if (!s.ok()) {
    ExecOn(db_, "DETACH snap", what).IgnoreError();
    return s;
  }
  uint64_t max_id = 0;
  bool has_sources = false;  // a schema-2 snapshot has none
  if (auto t = HasTable("snap", "sources"); t.ok()) {
    has_sources = *t;
  } else {
    s = t.status();
  }
  for (const std::string& name : maps) {
    if (!s.ok()) break;
    const std::string q = SqlQuote(name);
    Stmt exists(db_, "SELECT 1 FROM main.maps WHERE name = ?");
    exists.Bind(1, name);
    const bool present = exists.Step() == SQLITE_ROW;
    if (present && !replace) {
      s = absl::AlreadyExistsError(
          absl::StrCat("map '", name, "' exists; restore it with replace to overwrite it"));
      break;
    }
    if (present) {
      s = ExecOn(db_,
                 absl::StrCat("DELETE FROM main.places WHERE map = ", q,
                              "; DELETE FROM main.maps WHERE name = ", q),
                 what);
    }
    if (s.ok()) {
      s = ExecOn(db_,
                 absl::StrCat("INSERT INTO main.maps SELECT name, settings, created_at FROM "
                              "snap.maps WHERE name = ",
                              q),
                 what);
    }
    if (s.ok()) {
      s = ExecOn(
          db_,
          absl::StrCat("INSERT INTO main.places(", kPlaceRowColumns, ") SELECT ", kPlaceRowColumns,
                       " FROM snap.places WHERE map = ", q, " ORDER BY id"),
          what);
    }
    if (s.ok() && has_sources) {
      s = ExecOn(db_,
                 absl::StrCat("INSERT INTO main.sources SELECT map, id, data FROM snap.sources "
                              "WHERE map = ",
                              q, " ORDER BY id"),
                 what);
    }
    if (s.ok()) {
      Stmt m(db_, "SELECT COALESCE(MAX(id), 0) FROM snap.places WHERE map = ?");
      m.Bind(1, name);
      if (m.Step() == SQLITE_ROW) max_id = std::max<uint64_t>(max_id, m.Int(0));
    }
  }
  // Fresh ids continue after every restored one.
  if (s.ok()) {
    auto next = NextPlaceId();
    s = next.status();
    if (s.ok() && *next <= max_id) s = SetNextPlaceId(max_id + 1);
  }
  if (s.ok()) s = Commit();
  if (!s.ok()) ExecOn(db_, "ROLLBACK", what).IgnoreError();
  absl::Status detach = ExecOn(db_, "DETACH snap", what);
  if (!s.ok()) return s;
  if (!detach.ok()) spdlog::warn("{}", std::string(detach.message()));
  return absl::OkStatus();
}

absl::StatusOr<StoreUsage> SqliteStore::Usage() {
  std::lock_guard<std::mutex> lock(mu_);
  StoreUsage u;
  Stmt pages(db_,
             "SELECT (SELECT page_count FROM pragma_page_count()) * (SELECT page_size FROM "
             "pragma_page_size()), "
             "(SELECT freelist_count FROM pragma_freelist_count()) * (SELECT page_size FROM "
             "pragma_page_size())");
  HITPR_RETURN_IF_ERROR(pages.status());
  if (pages.Step() != SQLITE_ROW) return SqlError(db_, "page count");
  u.file_bytes = static_cast<uint64_t>(pages.Int(0));
  u.free_bytes = static_cast<uint64_t>(pages.Int(1));
  // Per map: the bytes of its rows' values (descriptor, geometry, attributes, texts, numbers).
  Stmt s(db_,
         "SELECT maps.name, (SELECT COALESCE(SUM(length(descriptor) + COALESCE(length(geometry), "
         "0) + length(attributes) + length(session) + length(model_version) + "
         "COALESCE(length(idem_key), 0) + 8 * 11), 0) FROM places WHERE places.map = maps.name) + "
         "(SELECT COALESCE(SUM(length(data)), 0) FROM sources WHERE sources.map = maps.name) "
         "FROM maps");
  HITPR_RETURN_IF_ERROR(s.status());
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) u.map_bytes[s.Text(0)] = static_cast<uint64_t>(s.Int(1));
  if (rc != SQLITE_DONE) return SqlError(db_, "map bytes");
  return u;
}

void SqliteStore::ReclaimSpace() {
  // Caller holds mu_. Returns the pages freed by deletes to the file system.
  if (auto s = Exec("PRAGMA incremental_vacuum"); !s.ok()) {
    spdlog::warn("store {}: reclaiming free pages failed: {}", path_, std::string(s.message()));
  }
}

// --- Jobs and re-embedding (docs/lifecycle.md) ----------------------------------------------

namespace {

constexpr char kJobColumns[] =
    "id, kind, map, model_version, state, done, total, created_at, finished_at, error, "
    "place_views";

absl::StatusOr<JobRecord> ReadJob(Stmt& s) {
  JobRecord j;
  j.id = static_cast<uint64_t>(s.Int(0));
  HITPR_ASSIGN_OR_RETURN(j.kind, ParseJobKind(s.Text(1)));
  j.map = s.Text(2);
  j.model_version = s.Text(3);
  HITPR_ASSIGN_OR_RETURN(j.state, ParseJobState(s.Text(4)));
  j.done = static_cast<uint64_t>(s.Int(5));
  j.total = static_cast<uint64_t>(s.Int(6));
  j.created_at = s.Double(7);
  j.finished_at = s.Double(8);
  j.error = s.Text(9);
  j.place_views = static_cast<int>(s.Int(10));
  return j;
}

}  // namespace

absl::StatusOr<JobRecord> SqliteStore::CreateJob(const JobRecord& job) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_,
         "INSERT INTO jobs(kind, map, model_version, state, done, total, created_at, finished_at, "
         "error, place_views) VALUES(?, ?, ?, ?, ?, ?, ?, 0, '', ?)");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, std::string(JobKindName(job.kind)));
  s.Bind(2, job.map);
  s.Bind(3, job.model_version);
  s.Bind(4, std::string(JobStateName(job.state)));
  s.Bind(5, static_cast<int64_t>(job.done));
  s.Bind(6, static_cast<int64_t>(job.total));
  s.Bind(7, job.created_at);
  s.Bind(8, static_cast<int64_t>(job.place_views));
  if (s.Step() != SQLITE_DONE) return SqlError(db_, "create job");
  JobRecord out = job;
  out.id = static_cast<uint64_t>(sqlite3_last_insert_rowid(db_));
  return out;
}

absl::StatusOr<JobRecord> SqliteStore::GetJob(uint64_t id) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kJobColumns, " FROM jobs WHERE id = ?").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, static_cast<int64_t>(std::min<uint64_t>(id, INT64_MAX)));
  const int rc = s.Step();
  if (rc == SQLITE_DONE) return absl::NotFoundError(absl::StrCat("job ", id, " does not exist"));
  if (rc != SQLITE_ROW) return SqlError(db_, "get job");
  return ReadJob(s);
}

absl::StatusOr<std::vector<JobRecord>> SqliteStore::ListJobs() {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, absl::StrCat("SELECT ", kJobColumns, " FROM jobs ORDER BY id").c_str());
  HITPR_RETURN_IF_ERROR(s.status());
  std::vector<JobRecord> out;
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    HITPR_ASSIGN_OR_RETURN(JobRecord j, ReadJob(s));
    out.push_back(std::move(j));
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "list jobs");
  return out;
}

absl::Status SqliteStore::FailJob(uint64_t id, const std::string& error, double now) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  Stmt u(db_, "UPDATE jobs SET state = 'failed', error = ?, finished_at = ? WHERE id = ?");
  Stmt d(db_, "DELETE FROM staged WHERE job = ?");
  absl::Status s = u.status().ok() ? d.status() : u.status();
  if (s.ok()) {
    u.Bind(1, error);
    u.Bind(2, now);
    u.Bind(3, static_cast<int64_t>(id));
    d.Bind(1, static_cast<int64_t>(id));
    if (u.Step() != SQLITE_DONE || d.Step() != SQLITE_DONE) s = SqlError(db_, "fail job");
  }
  if (s.ok()) s = Commit();
  if (!s.ok()) {
    Exec("ROLLBACK").IgnoreError();
    return s;
  }
  ReclaimSpace();
  return absl::OkStatus();
}

absl::StatusOr<uint64_t> SqliteStore::CountWithoutSource(const std::string& map) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_,
         "SELECT COUNT(*) FROM places p WHERE p.map = ? AND NOT EXISTS (SELECT 1 FROM sources s "
         "WHERE s.map = p.map AND s.id = p.id)");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, map);
  if (s.Step() != SQLITE_ROW) return SqlError(db_, "count places without source");
  return static_cast<uint64_t>(s.Int(0));
}

absl::StatusOr<uint64_t> SqliteStore::LastStagedId(uint64_t job) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT COALESCE(MAX(id), 0) FROM staged WHERE job = ?");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, static_cast<int64_t>(job));
  if (s.Step() != SQLITE_ROW) return SqlError(db_, "last staged id");
  return static_cast<uint64_t>(s.Int(0));
}

absl::StatusOr<std::vector<std::pair<uint64_t, std::vector<float>>>> SqliteStore::ListStaged(
    const JobRecord& job, uint64_t after_id, int limit) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_,
         "SELECT id, descriptor FROM staged WHERE map = ? AND job = ? AND id > ? ORDER BY id "
         "LIMIT ?");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, job.map);
  s.Bind(2, static_cast<int64_t>(job.id));
  s.Bind(3, static_cast<int64_t>(std::min<uint64_t>(after_id, INT64_MAX)));
  s.Bind(4, static_cast<int64_t>(limit));
  std::vector<std::pair<uint64_t, std::vector<float>>> out;
  int rc;
  while ((rc = s.Step()) == SQLITE_ROW) {
    const std::string blob = s.Blob(1);
    std::vector<float> v(blob.size() / sizeof(float));
    std::memcpy(v.data(), blob.data(), v.size() * sizeof(float));
    out.emplace_back(static_cast<uint64_t>(s.Int(0)), std::move(v));
  }
  if (rc != SQLITE_DONE) return SqlError(db_, "list staged descriptors");
  return out;
}

absl::StatusOr<uint64_t> SqliteStore::CountStaged(const JobRecord& job) {
  std::lock_guard<std::mutex> lock(mu_);
  Stmt s(db_, "SELECT COUNT(*) FROM staged WHERE map = ? AND job = ?");
  HITPR_RETURN_IF_ERROR(s.status());
  s.Bind(1, job.map);
  s.Bind(2, static_cast<int64_t>(job.id));
  if (s.Step() != SQLITE_ROW) return SqlError(db_, "count staged descriptors");
  return static_cast<uint64_t>(s.Int(0));
}

absl::Status SqliteStore::StageDescriptors(
    const JobRecord& job, const std::vector<std::pair<uint64_t, std::vector<float>>>& rows,
    uint64_t done) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  // A place deleted since it was read has no row to stage against: skipped (not an error).
  Stmt ins(db_,
           "INSERT OR REPLACE INTO staged(map, id, job, descriptor) SELECT ?, ?, ?, ? WHERE "
           "EXISTS (SELECT 1 FROM places WHERE map = ?1 AND id = ?2)");
  Stmt upd(db_, "UPDATE jobs SET done = ? WHERE id = ? AND state = 'running'");
  absl::Status s = ins.status().ok() ? upd.status() : ins.status();
  for (std::size_t i = 0; s.ok() && i < rows.size(); ++i) {
    ins.Reset();
    ins.Bind(1, job.map);
    ins.Bind(2, static_cast<int64_t>(rows[i].first));
    ins.Bind(3, static_cast<int64_t>(job.id));
    ins.BindBlob(4, rows[i].second.data(), rows[i].second.size() * sizeof(float));
    if (ins.Step() != SQLITE_DONE) s = SqlError(db_, "stage descriptor");
  }
  if (s.ok()) {
    upd.Bind(1, static_cast<int64_t>(done));
    upd.Bind(2, static_cast<int64_t>(job.id));
    if (upd.Step() != SQLITE_DONE) s = SqlError(db_, "job progress");
  }
  if (s.ok()) s = Commit();
  if (!s.ok()) Exec("ROLLBACK").IgnoreError();
  return s;
}

absl::StatusOr<uint64_t> SqliteStore::CompleteReembed(const JobRecord& job, double now) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
  auto fail = [&](absl::Status e) {
    Exec("ROLLBACK").IgnoreError();
    return e;
  };
  Stmt missing(db_,
               "SELECT COUNT(*), MIN(p.id) FROM places p WHERE p.map = ? AND NOT EXISTS (SELECT 1 "
               "FROM staged s WHERE s.map = p.map AND s.id = p.id AND s.job = ?)");
  if (!missing.status().ok()) return fail(missing.status());
  missing.Bind(1, job.map);
  missing.Bind(2, static_cast<int64_t>(job.id));
  if (missing.Step() != SQLITE_ROW) return fail(SqlError(db_, "check staged descriptors"));
  if (missing.Int(0) != 0) {
    return fail(absl::FailedPreconditionError(
        absl::StrCat(missing.Int(0), " places of map '", job.map,
                     "' have no re-embedded descriptor (first: place ", missing.Int(1), ")")));
  }
  Stmt upd(db_,
           "UPDATE places SET descriptor = (SELECT s.descriptor FROM staged s WHERE s.map = "
           "places.map AND s.id = places.id), model_version = ? WHERE map = ?");
  if (!upd.status().ok()) return fail(upd.status());
  upd.Bind(1, job.model_version);
  upd.Bind(2, job.map);
  if (upd.Step() != SQLITE_DONE) return fail(SqlError(db_, "replace descriptors"));
  const uint64_t n = static_cast<uint64_t>(sqlite3_changes(db_));
  if (job.place_views >= 0) {
    // The map's place views change with its descriptors, in the same transaction.
    Stmt get(db_, "SELECT settings FROM maps WHERE name = ?");
    if (!get.status().ok()) return fail(get.status());
    get.Bind(1, job.map);
    if (get.Step() != SQLITE_ROW) return fail(SqlError(db_, "read the map's settings"));
    auto settings = DecodeSettings(get.Text(0));
    if (!settings.ok()) return fail(settings.status());
    settings->place_views = job.place_views;
    Stmt set(db_, "UPDATE maps SET settings = ? WHERE name = ?");
    if (!set.status().ok()) return fail(set.status());
    set.Bind(1, EncodeSettings(*settings));
    set.Bind(2, job.map);
    if (set.Step() != SQLITE_DONE) return fail(SqlError(db_, "set the map's place views"));
  }
  Stmt del(db_, "DELETE FROM staged WHERE map = ?");
  if (!del.status().ok()) return fail(del.status());
  del.Bind(1, job.map);
  if (del.Step() != SQLITE_DONE) return fail(SqlError(db_, "clear staged descriptors"));
  Stmt fin(db_,
           "UPDATE jobs SET state = 'done', done = ?, total = ?, finished_at = ? WHERE id = ?");
  if (!fin.status().ok()) return fail(fin.status());
  fin.Bind(1, static_cast<int64_t>(n));
  fin.Bind(2, static_cast<int64_t>(n));
  fin.Bind(3, now);
  fin.Bind(4, static_cast<int64_t>(job.id));
  if (fin.Step() != SQLITE_DONE) return fail(SqlError(db_, "finish job"));
  if (auto s = Commit(); !s.ok()) return fail(s);
  ReclaimSpace();
  return n;
}

}  // namespace hitpr::server
