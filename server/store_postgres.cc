#include "server/store_postgres.h"

#include <endian.h>
#include <libpq-fe.h>
#include <poll.h>

#include <chrono>
#include <cstring>
#include <map>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/status.h"
#include "fmt/format.h"
#include "server/metrics.h"
#include "spdlog/spdlog.h"

namespace hitpr::server {

namespace {

// The schema of this backend, versioned in hitpr_meta.schema_version and migrated at start.
constexpr int kSchemaVersion = 1;
constexpr char kSchemaSql[] =
    "CREATE TABLE IF NOT EXISTS hitpr_meta(key text PRIMARY KEY, value text NOT NULL);"
    "CREATE TABLE IF NOT EXISTS hitpr_maps(name text PRIMARY KEY, settings text NOT NULL, "
    "created_at float8 NOT NULL, incarnation int8 NOT NULL);"
    "CREATE TABLE IF NOT EXISTS hitpr_places(map text NOT NULL REFERENCES hitpr_maps(name) ON "
    "DELETE CASCADE, id int8 NOT NULL, session text NOT NULL, timestamp float8 NOT NULL, "
    "has_pose bool NOT NULL, px float8, py float8, pz float8, qw float8, qx float8, qy float8, "
    "qz float8, attributes bytea NOT NULL, model_version text NOT NULL, idem_key text, "
    "content_hash int8 NOT NULL, descriptor bytea NOT NULL, geometry bytea, "
    "PRIMARY KEY(map, id));"
    "CREATE UNIQUE INDEX IF NOT EXISTS hitpr_places_idem ON hitpr_places(map, idem_key) WHERE "
    "idem_key IS NOT NULL;"
    "CREATE INDEX IF NOT EXISTS hitpr_places_session ON hitpr_places(map, session);"
    "CREATE TABLE IF NOT EXISTS hitpr_sources(map text NOT NULL, id int8 NOT NULL, data bytea "
    "NOT NULL, PRIMARY KEY(map, id), FOREIGN KEY(map, id) REFERENCES hitpr_places(map, id) ON "
    "DELETE CASCADE);"
    // The change feed: one row per place added or deleted, map created or deleted.
    "CREATE TABLE IF NOT EXISTS hitpr_changes(seq int8 NOT NULL, kind int2 NOT NULL, map text "
    "NOT NULL, incarnation int8 NOT NULL, place_id int8 NOT NULL);"
    "CREATE INDEX IF NOT EXISTS hitpr_changes_seq ON hitpr_changes(seq);"
    // What each replica has applied of the feed, and when it said so: the feed is kept from the
    // oldest applied sequence of the replicas heard from recently (ReportApplied).
    "CREATE TABLE IF NOT EXISTS hitpr_replicas(name text PRIMARY KEY, applied int8 NOT NULL, "
    "seen_at timestamptz NOT NULL DEFAULT now());"
    // Index data kept for servers that have none of their own (Store::PutIndexData). Added
    // within schema 1: a server that does not know the table leaves it alone.
    "CREATE TABLE IF NOT EXISTS hitpr_index_data(map text NOT NULL REFERENCES hitpr_maps(name) "
    "ON DELETE CASCADE, kind text NOT NULL, data bytea NOT NULL, PRIMARY KEY(map, kind));"
    "INSERT INTO hitpr_meta VALUES('sequence', '0'), ('next_place_id', '1') ON CONFLICT DO "
    "NOTHING;";
// pg_advisory_lock key of schema migration ("hitpr" in ASCII).
constexpr char kMigrationLock[] = "SELECT pg_advisory_lock(448378203762)";
constexpr char kMigrationUnlock[] = "SELECT pg_advisory_unlock(448378203762)";

constexpr char kPlaceColumns[] =
    "p.map, p.id, p.session, p.timestamp, p.has_pose, p.px, p.py, p.pz, p.qw, p.qx, p.qy, p.qz, "
    "p.attributes, p.model_version, p.idem_key, p.content_hash";
constexpr int kPlaceColumnCount = 16;

// One query parameter: text, or binary (bytea), or NULL.
struct Param {
  std::string value;
  bool binary = false;
  bool null = false;
  static Param Text(std::string v) { return {std::move(v), false, false}; }
  static Param Int(int64_t v) { return {std::to_string(v), false, false}; }
  static Param U64(uint64_t v) { return Int(static_cast<int64_t>(v)); }
  static Param Real(double v) { return {fmt::format("{}", v), false, false}; }
  static Param Bool(bool v) { return {v ? "t" : "f", false, false}; }
  static Param Bytes(std::string v) { return {std::move(v), true, false}; }
  static Param Null() { return {"", false, true}; }
  static Param Ids(const std::vector<uint64_t>& ids) {
    return Text(absl::StrCat("{", absl::StrJoin(ids, ","), "}"));
  }
};

// A result in binary format (every column of a type decoded below).
class Result {
 public:
  explicit Result(PGresult* r) : r_(r) {}
  Result(Result&& o) noexcept : r_(o.r_) { o.r_ = nullptr; }
  Result& operator=(Result&&) = delete;
  ~Result() { PQclear(r_); }
  int rows() const { return PQntuples(r_); }
  bool null(int row, int col) const { return PQgetisnull(r_, row, col); }
  std::string bytes(int row, int col) const {
    return std::string(PQgetvalue(r_, row, col), PQgetlength(r_, row, col));
  }
  int64_t i64(int row, int col) const {
    if (PQgetlength(r_, row, col) == 2) {
      uint16_t v;
      std::memcpy(&v, PQgetvalue(r_, row, col), 2);
      return static_cast<int16_t>(be16toh(v));
    }
    uint64_t v = 0;
    std::memcpy(&v, PQgetvalue(r_, row, col), 8);
    return static_cast<int64_t>(be64toh(v));
  }
  uint64_t u64(int row, int col) const { return static_cast<uint64_t>(i64(row, col)); }
  double f64(int row, int col) const {
    uint64_t v = 0;
    std::memcpy(&v, PQgetvalue(r_, row, col), 8);
    v = be64toh(v);
    double d;
    std::memcpy(&d, &v, 8);
    return d;
  }
  bool boolean(int row, int col) const { return PQgetvalue(r_, row, col)[0] != 0; }
  uint64_t affected() const {
    const char* n = PQcmdTuples(r_);
    return n && *n ? std::strtoull(n, nullptr, 10) : 0;
  }

 private:
  PGresult* r_;
};

std::string Bytes(const std::vector<float>& v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(float));
}

std::vector<float> Floats(const std::string& b) {
  std::vector<float> v(b.size() / sizeof(float));
  std::memcpy(v.data(), b.data(), v.size() * sizeof(float));
  return v;
}

// Columns kPlaceColumns from `col` on.
PlaceRecord ReadPlace(const Result& r, int row, int col) {
  PlaceRecord p;
  p.map = r.bytes(row, col);
  p.id = r.u64(row, col + 1);
  p.session = r.bytes(row, col + 2);
  p.timestamp = r.f64(row, col + 3);
  if (r.boolean(row, col + 4)) {
    PoseData pose;
    for (int a = 0; a < 3; ++a) pose.position[a] = r.f64(row, col + 5 + a);
    for (int a = 0; a < 4; ++a) pose.orientation[a] = r.f64(row, col + 8 + a);
    p.pose = pose;
  }
  p.attributes = DecodeAttributes(r.bytes(row, col + 12));
  p.model_version = r.bytes(row, col + 13);
  p.idempotency_key = r.null(row, col + 14) ? "" : r.bytes(row, col + 14);
  p.content_hash = r.u64(row, col + 15);
  return p;
}

}  // namespace

// One connection: reconnects when it was lost, maps errors to status codes (STYLE.md: a lost
// or refused connection is UNAVAILABLE, never INTERNAL).
class PostgresStore::Session {
 public:
  explicit Session(std::string url) : url_(std::move(url)) {}
  ~Session() { PQfinish(conn_); }
  PGconn* conn() const { return conn_; }

  // Connected, or Unavailable with libpq's reason.
  absl::Status Connect() {
    if (conn_ && PQstatus(conn_) == CONNECTION_OK) return absl::OkStatus();
    if (in_transaction_) {
      // Never reconnect in the middle of a transaction: its statements would run outside it,
      // and a COMMIT on a new connection would "succeed" with nothing committed.
      return absl::UnavailableError(
          "store postgres: the connection was lost inside a transaction (rolled back; retry)");
    }
    PQfinish(conn_);
    conn_ = PQconnectdb(url_.c_str());
    if (PQstatus(conn_) != CONNECTION_OK) {
      std::string why = conn_ ? PQerrorMessage(conn_) : "out of memory";
      while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
      PQfinish(conn_);
      conn_ = nullptr;
      return absl::UnavailableError(
          absl::StrCat("store ", RedactUrl(url_), ": cannot connect: ", why));
    }
    // Quiet: NOTICEs (e.g. "relation already exists, skipping") are not errors.
    PQsetNoticeProcessor(
        conn_, [](void*, const char*) {}, nullptr);
    fresh_ = true;
    return absl::OkStatus();
  }
  // True once after each new connection (LISTEN has to be sent again).
  bool TakeFresh() { return std::exchange(fresh_, false); }
  // Drops the connection; the next call reconnects.
  void Reset() {
    PQfinish(conn_);
    conn_ = nullptr;
  }

  absl::StatusOr<Result> Exec(const std::string& sql, const std::vector<Param>& params = {},
                              const char* what = "query") {
    HITPR_RETURN_IF_ERROR(Connect());
    std::vector<const char*> values(params.size());
    std::vector<int> lengths(params.size()), formats(params.size());
    for (std::size_t i = 0; i < params.size(); ++i) {
      values[i] = params[i].null ? nullptr : params[i].value.data();
      lengths[i] = static_cast<int>(params[i].value.size());
      formats[i] = params[i].binary ? 1 : 0;
    }
    PGresult* r = PQexecParams(conn_, sql.c_str(), static_cast<int>(params.size()), nullptr,
                               values.data(), lengths.data(), formats.data(), /*binary=*/1);
    Result result(r);
    const ExecStatusType st = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
    if (st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK) return result;
    return Error(r, what);
  }

  // Statements without parameters and results (schema, BEGIN, COMMIT, ROLLBACK).
  absl::Status Run(const char* sql, const char* what) {
    HITPR_RETURN_IF_ERROR(Connect());
    PGresult* r = PQexec(conn_, sql);
    Result result(r);
    const ExecStatusType st = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
    if (st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK) return absl::OkStatus();
    return Error(r, what);
  }

  // BEGIN, then `body` (a status), then COMMIT (timed into the store-commit histogram);
  // ROLLBACK when anything fails. Connection loss anywhere is UNAVAILABLE: the caller never
  // acknowledges what may not have committed.
  template <typename Body>
  absl::Status Transaction(Body body) {
    HITPR_RETURN_IF_ERROR(Run("BEGIN", "begin"));
    in_transaction_ = true;
    absl::Status s = body();
    if (s.ok()) {
      const auto t0 = std::chrono::steady_clock::now();
      s = Run("COMMIT", "commit");
      Metrics::Global().ObserveCommit(
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    } else if (conn_ && PQstatus(conn_) == CONNECTION_OK) {
      Run("ROLLBACK", "rollback").IgnoreError();
    }
    in_transaction_ = false;
    return s;
  }

  // Inside a write transaction: takes the next change sequence. The row lock on the counter
  // is held until COMMIT, so writers commit in sequence order and no sequence is skipped (a
  // rolled-back transaction gives its sequence back).
  absl::StatusOr<uint64_t> NextSequence() {
    HITPR_ASSIGN_OR_RETURN(Result r,
                           Exec("UPDATE hitpr_meta SET value = (value::int8 + 1)::text WHERE key = "
                                "'sequence' RETURNING value::int8",
                                {}, "next sequence"));
    if (r.rows() != 1) return absl::DataLossError("store postgres: hitpr_meta.sequence is missing");
    return r.u64(0, 0);
  }
  absl::Status Notify(uint64_t seq) {
    return Exec("SELECT pg_notify('hitpr_changes', $1)", {Param::U64(seq)}, "notify").status();
  }

  absl::Status Error(PGresult* r, const char* what) {
    std::string msg = r ? PQresultErrorMessage(r) : "";
    if (msg.empty() && conn_) msg = PQerrorMessage(conn_);
    while (!msg.empty() && (msg.back() == '\n' || msg.back() == ' ')) msg.pop_back();
    const char* state = r ? PQresultErrorField(r, PG_DIAG_SQLSTATE) : nullptr;
    const std::string code = state ? state : "";
    const std::string text = absl::StrCat("store postgres: ", what, ": ", msg);
    if (!conn_ || PQstatus(conn_) != CONNECTION_OK) {
      PQfinish(conn_);
      conn_ = nullptr;  // the next call reconnects
      return absl::UnavailableError(absl::StrCat(text, " (connection lost; retry)"));
    }
    if (code == "23505") return absl::AlreadyExistsError(text);
    if (code == "23503") return absl::NotFoundError(text);
    if (code == "40001" || code == "40P01") return absl::AbortedError(text);
    if (absl::StartsWith(code, "08") || code == "57P01" || code == "57P02" || code == "57P03") {
      return absl::UnavailableError(text);
    }
    if (code == "53100") return absl::ResourceExhaustedError(absl::StrCat(text, " (disk full)"));
    if (absl::StartsWith(code, "53")) return absl::ResourceExhaustedError(text);
    if (code == "22P02" || code == "22003") return absl::InvalidArgumentError(text);
    return absl::InternalError(text);
  }

 private:
  std::string url_;
  PGconn* conn_ = nullptr;
  bool fresh_ = false;
  bool in_transaction_ = false;
};

PostgresStore::PostgresStore(std::string url)
    : url_(std::move(url)),
      main_(std::make_unique<Session>(url_)),
      listen_(std::make_unique<Session>(url_)) {}

PostgresStore::~PostgresStore() = default;

std::string PostgresStore::Describe() const { return RedactUrl(url_); }

absl::StatusOr<std::unique_ptr<PostgresStore>> PostgresStore::Open(const StoreOptions& options,
                                                                   double wait_s) {
  std::unique_ptr<PostgresStore> store(new PostgresStore(options.url));
  const auto until = std::chrono::steady_clock::now() +
                     std::chrono::milliseconds(static_cast<int64_t>(wait_s * 1000));
  for (int attempt = 1;; ++attempt) {
    absl::Status s = store->main_->Connect();
    if (s.ok()) break;
    if (std::chrono::steady_clock::now() >= until) return s;
    if (attempt == 1)
      spdlog::warn("{}; retrying for up to {:.0f} s", std::string(s.message()), wait_s);
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
  }
  HITPR_RETURN_IF_ERROR(store->Migrate());
  spdlog::info("store {}: postgres, schema {}", store->Describe(), kSchemaVersion);
  return store;
}

absl::Status PostgresStore::Migrate() {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  // One replica migrates at a time; the others wait here, then find the schema current.
  HITPR_RETURN_IF_ERROR(s.Exec(kMigrationLock, {}, "migration lock").status());
  absl::Status st = s.Transaction([&]() -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(
        Result has, s.Exec("SELECT count(*) FROM pg_tables WHERE tablename = 'hitpr_meta' AND "
                           "schemaname = current_schema()",
                           {}, "schema"));
    if (has.i64(0, 0) > 0) {
      HITPR_ASSIGN_OR_RETURN(Result v,
                             s.Exec("SELECT value FROM hitpr_meta WHERE key = 'schema_version'", {},
                                    "schema version"));
      if (v.rows() == 1) {
        int version = 0;
        const std::string text = v.bytes(0, 0);
        if (!absl::SimpleAtoi(text, &version) || version > kSchemaVersion) {
          return absl::FailedPreconditionError(
              absl::StrCat("store ", Describe(), ": schema version ", text,
                           " is newer than this server understands (", kSchemaVersion,
                           "); use a newer hitpr-server"));
        }
      }
    }
    HITPR_RETURN_IF_ERROR(s.Run(kSchemaSql, "create schema"));
    return s
        .Exec(
            "INSERT INTO hitpr_meta VALUES('schema_version', $1) ON CONFLICT(key) DO "
            "UPDATE SET value = excluded.value",
            {Param::Int(kSchemaVersion)}, "schema version")
        .status();
  });
  s.Exec(kMigrationUnlock, {}, "migration unlock").status().IgnoreError();
  return st;
}

absl::StatusOr<uint64_t> PostgresStore::CreateMap(const MapRecord& map) {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  uint64_t seq = 0;
  absl::Status st = s.Transaction([&]() -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(seq, s.NextSequence());
    auto ins = s.Exec(
        "INSERT INTO hitpr_maps(name, settings, created_at, incarnation) VALUES($1, $2, $3, $4)",
        {Param::Text(map.name), Param::Text(EncodeSettings(map.settings)),
         Param::Real(map.created_at), Param::U64(seq)},
        "create map");
    if (ins.status().code() == absl::StatusCode::kAlreadyExists) {
      return absl::AlreadyExistsError(absl::StrCat("map '", map.name, "' already exists"));
    }
    HITPR_RETURN_IF_ERROR(ins.status());
    HITPR_RETURN_IF_ERROR(s.Exec("INSERT INTO hitpr_changes VALUES($1, 3, $2, $1, 0)",
                                 {Param::U64(seq), Param::Text(map.name)}, "record change")
                              .status());
    return s.Notify(seq);
  });
  HITPR_RETURN_IF_ERROR(st);
  return seq;
}

absl::StatusOr<std::vector<MapRecord>> PostgresStore::ListMaps() {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec("SELECT name, settings, created_at, incarnation FROM hitpr_maps ORDER "
                            "BY name",
                            {}, "list maps"));
  std::vector<MapRecord> out;
  for (int i = 0; i < r.rows(); ++i) {
    MapRecord m;
    m.name = r.bytes(i, 0);
    HITPR_ASSIGN_OR_RETURN(m.settings, DecodeSettings(r.bytes(i, 1)));
    m.created_at = r.f64(i, 2);
    m.incarnation = r.u64(i, 3);
    out.push_back(std::move(m));
  }
  return out;
}

absl::StatusOr<uint64_t> PostgresStore::DeleteMap(const std::string& name, uint64_t* sequence) {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  uint64_t seq = 0, n = 0;
  absl::Status st = s.Transaction([&]() -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(seq, s.NextSequence());
    HITPR_ASSIGN_OR_RETURN(Result m,
                           s.Exec("SELECT incarnation FROM hitpr_maps WHERE name = $1 FOR UPDATE",
                                  {Param::Text(name)}, "delete map"));
    if (m.rows() == 0) return absl::NotFoundError(absl::StrCat("map '", name, "' does not exist"));
    const uint64_t incarnation = m.u64(0, 0);
    HITPR_ASSIGN_OR_RETURN(Result d, s.Exec("DELETE FROM hitpr_places WHERE map = $1",
                                            {Param::Text(name)}, "delete map places"));
    n = d.affected();
    HITPR_RETURN_IF_ERROR(
        s.Exec("DELETE FROM hitpr_maps WHERE name = $1", {Param::Text(name)}, "delete map")
            .status());
    HITPR_RETURN_IF_ERROR(s.Exec("INSERT INTO hitpr_changes VALUES($1, 4, $2, $3, 0)",
                                 {Param::U64(seq), Param::Text(name), Param::U64(incarnation)},
                                 "record change")
                              .status());
    return s.Notify(seq);
  });
  HITPR_RETURN_IF_ERROR(st);
  if (sequence) *sequence = seq;
  return n;
}

absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> PostgresStore::FindKey(
    const std::string& map, const std::string& key) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(Result r,
                         main_->Exec("SELECT id, content_hash FROM hitpr_places WHERE map = $1 AND "
                                     "idem_key = $2",
                                     {Param::Text(map), Param::Text(key)}, "find key"));
  if (r.rows() == 0) return std::optional<std::pair<uint64_t, uint64_t>>();
  return std::optional<std::pair<uint64_t, uint64_t>>(std::make_pair(r.u64(0, 0), r.u64(0, 1)));
}

absl::StatusOr<std::vector<InsertResult>> PostgresStore::InsertPlaces(
    std::vector<PlaceRecord>& places, uint64_t* sequence) {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  std::vector<InsertResult> results(places.size());
  uint64_t seq = 0;
  absl::Status st = s.Transaction([&]() -> absl::Status {
    // The sequence's row lock first: writers of every replica are serialised from here, so the
    // key lookups below see every key committed before.
    HITPR_ASSIGN_OR_RETURN(seq, s.NextSequence());
    HITPR_ASSIGN_OR_RETURN(
        Result nx, s.Exec("SELECT value::int8 FROM hitpr_meta WHERE key = 'next_place_id'", {},
                          "next place id"));
    if (nx.rows() != 1) {
      return absl::DataLossError("store postgres: hitpr_meta.next_place_id is missing");
    }
    uint64_t next = nx.u64(0, 0);
    std::map<std::string, std::vector<uint64_t>> added;  // per map
    std::map<std::pair<std::string, std::string>, std::pair<uint64_t, uint64_t>> group_keys;
    for (std::size_t i = 0; i < places.size(); ++i) {
      PlaceRecord& p = places[i];
      if (!p.idempotency_key.empty()) {
        std::optional<std::pair<uint64_t, uint64_t>> existing;
        if (auto it = group_keys.find({p.map, p.idempotency_key}); it != group_keys.end()) {
          existing = it->second;
        } else {
          HITPR_ASSIGN_OR_RETURN(
              Result f, s.Exec("SELECT id, content_hash FROM hitpr_places WHERE map = $1 AND "
                               "idem_key = $2",
                               {Param::Text(p.map), Param::Text(p.idempotency_key)}, "find key"));
          if (f.rows() == 1) existing = std::make_pair(f.u64(0, 0), f.u64(0, 1));
        }
        if (existing) {
          results[i] = KeyAlreadyUsed(p, *existing);
          continue;
        }
      }
      const PoseData pose = p.pose.value_or(PoseData{});
      std::vector<Param> v = {Param::Text(p.map), Param::U64(next), Param::Text(p.session),
                              Param::Real(p.timestamp), Param::Bool(p.pose.has_value())};
      for (int a = 0; a < 3; ++a) v.push_back(Param::Real(pose.position[a]));
      for (int a = 0; a < 4; ++a) v.push_back(Param::Real(pose.orientation[a]));
      v.push_back(Param::Bytes(EncodeAttributes(p.attributes)));
      v.push_back(Param::Text(p.model_version));
      v.push_back(p.idempotency_key.empty() ? Param::Null() : Param::Text(p.idempotency_key));
      v.push_back(Param::U64(p.content_hash));
      v.push_back(Param::Bytes(Bytes(p.descriptor)));
      v.push_back(p.geometry.empty() ? Param::Null() : Param::Bytes(p.geometry));
      auto ins = s.Exec(
          "INSERT INTO hitpr_places(map, id, session, timestamp, has_pose, px, py, pz, qw, qx, "
          "qy, qz, attributes, model_version, idem_key, content_hash, descriptor, geometry) "
          "VALUES($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, "
          "$18)",
          v, "insert place");
      if (ins.status().code() == absl::StatusCode::kNotFound) {
        return absl::NotFoundError(absl::StrCat("map '", p.map, "' does not exist"));
      }
      if (ins.status().code() == absl::StatusCode::kAlreadyExists) {
        // Cannot happen under the sequence lock; if it does, the whole group is retried.
        return absl::AbortedError(absl::StrCat("store postgres: ", ins.status().message()));
      }
      HITPR_RETURN_IF_ERROR(ins.status());
      if (!p.source.empty()) {
        HITPR_RETURN_IF_ERROR(s.Exec("INSERT INTO hitpr_sources(map, id, data) VALUES($1, $2, $3)",
                                     {Param::Text(p.map), Param::U64(next), Param::Bytes(p.source)},
                                     "insert model source")
                                  .status());
      }
      p.id = next++;
      results[i] = {absl::OkStatus(), p.id, false};
      added[p.map].push_back(p.id);
      if (!p.idempotency_key.empty()) {
        group_keys[{p.map, p.idempotency_key}] = {p.id, p.content_hash};
      }
    }
    for (const auto& [map, ids] : added) {
      HITPR_RETURN_IF_ERROR(
          s.Exec("INSERT INTO hitpr_changes SELECT $1, 1, $2, m.incarnation, unnest($3::int8[]) "
                 "FROM hitpr_maps m WHERE m.name = $2",
                 {Param::U64(seq), Param::Text(map), Param::Ids(ids)}, "record changes")
              .status());
    }
    HITPR_RETURN_IF_ERROR(s.Exec("UPDATE hitpr_meta SET value = $1 WHERE key = 'next_place_id'",
                                 {Param::Text(std::to_string(next))}, "next place id")
                              .status());
    return s.Notify(seq);
  });
  HITPR_RETURN_IF_ERROR(st);
  if (sequence) *sequence = seq;
  return results;
}

absl::StatusOr<PlaceRecord> PostgresStore::GetPlace(const std::string& map, uint64_t id,
                                                    bool with_descriptor, bool with_geometry) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec(absl::StrCat("SELECT ", kPlaceColumns, ", ",
                                         with_descriptor ? "p.descriptor" : "NULL::bytea", ", ",
                                         with_geometry ? "p.geometry" : "NULL::bytea",
                                         " FROM hitpr_places p WHERE p.map = $1 AND p.id = $2"),
                            {Param::Text(map), Param::U64(id)}, "get place"));
  if (r.rows() == 0) {
    return absl::NotFoundError(absl::StrCat("place ", id, " does not exist in map '", map, "'"));
  }
  PlaceRecord p = ReadPlace(r, 0, 0);
  if (with_descriptor) p.descriptor = Floats(r.bytes(0, kPlaceColumnCount));
  if (with_geometry && !r.null(0, kPlaceColumnCount + 1)) {
    p.geometry = r.bytes(0, kPlaceColumnCount + 1);
  }
  return p;
}

absl::StatusOr<std::vector<PlaceRecord>> PostgresStore::GetPlaces(
    const std::string& map, const std::vector<uint64_t>& ids) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec(absl::StrCat("SELECT ", kPlaceColumns,
                                         " FROM hitpr_places p WHERE p.map = $1 AND p.id = "
                                         "ANY($2::int8[])"),
                            {Param::Text(map), Param::Ids(ids)}, "get places"));
  std::map<uint64_t, PlaceRecord> by_id;
  for (int i = 0; i < r.rows(); ++i) {
    PlaceRecord p = ReadPlace(r, i, 0);
    by_id.emplace(p.id, std::move(p));
  }
  std::vector<PlaceRecord> out;
  out.reserve(ids.size());
  for (uint64_t id : ids) {
    auto it = by_id.find(id);
    if (it == by_id.end()) {
      return absl::NotFoundError(absl::StrCat("place ", id, " does not exist in map '", map, "'"));
    }
    out.push_back(it->second);
  }
  return out;
}

absl::StatusOr<std::vector<std::string>> PostgresStore::GetGeometries(
    const std::string& map, const std::vector<uint64_t>& ids) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec("SELECT id, geometry FROM hitpr_places WHERE map = $1 AND id = "
                            "ANY($2::int8[]) AND geometry IS NOT NULL",
                            {Param::Text(map), Param::Ids(ids)}, "get geometries"));
  std::map<uint64_t, std::string> by_id;
  for (int i = 0; i < r.rows(); ++i) by_id[r.u64(i, 0)] = r.bytes(i, 1);
  std::vector<std::string> out;
  out.reserve(ids.size());
  for (uint64_t id : ids) {
    auto it = by_id.find(id);
    out.push_back(it == by_id.end() ? std::string() : it->second);
  }
  return out;
}

absl::StatusOr<std::vector<uint64_t>> PostgresStore::DeletePlaces(const std::string& map,
                                                                  const std::vector<uint64_t>& ids,
                                                                  const std::string& session,
                                                                  uint64_t* sequence) {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  uint64_t seq = 0;
  std::vector<uint64_t> deleted;
  absl::Status st = s.Transaction([&]() -> absl::Status {
    deleted.clear();
    HITPR_ASSIGN_OR_RETURN(seq, s.NextSequence());
    if (!ids.empty()) {
      HITPR_ASSIGN_OR_RETURN(
          Result r, s.Exec("DELETE FROM hitpr_places WHERE map = $1 AND id = ANY($2::int8[]) "
                           "RETURNING id",
                           {Param::Text(map), Param::Ids(ids)}, "delete places"));
      for (int i = 0; i < r.rows(); ++i) deleted.push_back(r.u64(i, 0));
    }
    if (!session.empty()) {
      HITPR_ASSIGN_OR_RETURN(
          Result r, s.Exec("DELETE FROM hitpr_places WHERE map = $1 AND session = $2 RETURNING id",
                           {Param::Text(map), Param::Text(session)}, "delete session"));
      for (int i = 0; i < r.rows(); ++i) deleted.push_back(r.u64(i, 0));
    }
    if (deleted.empty()) return absl::OkStatus();
    HITPR_RETURN_IF_ERROR(
        s.Exec("INSERT INTO hitpr_changes SELECT $1, 2, $2, m.incarnation, unnest($3::int8[]) "
               "FROM hitpr_maps m WHERE m.name = $2",
               {Param::U64(seq), Param::Text(map), Param::Ids(deleted)}, "record changes")
            .status());
    return s.Notify(seq);
  });
  HITPR_RETURN_IF_ERROR(st);
  if (sequence) *sequence = seq;
  return deleted;
}

absl::Status PostgresStore::ForEachPlace(const std::string& map,
                                         const std::function<void(const PlaceRecord&)>& fn) {
  // In pages, so that a large map never sits in one result. (Pages are separate statements:
  // a place added meanwhile may or may not be seen, as with a scan under concurrent ingest;
  // callers that need every change follow the feed from a sequence read before.)
  uint64_t after = 0;
  for (;;) {
    HITPR_ASSIGN_OR_RETURN(auto page, ListPlaces(map, after, 2000, false, false));
    for (const PlaceRecord& p : page) fn(p);
    if (page.size() < 2000) return absl::OkStatus();
    after = page.back().id;
  }
}

absl::StatusOr<uint64_t> PostgresStore::CountPlaces(const std::string& map) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(Result r, main_->Exec("SELECT count(*) FROM hitpr_places WHERE map = $1",
                                               {Param::Text(map)}, "count"));
  return r.u64(0, 0);
}

absl::StatusOr<std::vector<PlaceRecord>> PostgresStore::ListPlaces(const std::string& map,
                                                                   uint64_t after_id, int limit,
                                                                   bool with_geometry,
                                                                   bool with_source) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r,
      main_->Exec(absl::StrCat("SELECT ", kPlaceColumns, ", p.descriptor, ",
                               with_geometry ? "p.geometry" : "NULL::bytea", ", ",
                               with_source ? "(SELECT data FROM hitpr_sources s WHERE s.map = "
                                             "p.map AND s.id = p.id)"
                                           : "NULL::bytea",
                               " FROM hitpr_places p WHERE p.map = $1 AND p.id > $2 ORDER BY "
                               "p.id LIMIT $3"),
                  {Param::Text(map), Param::U64(std::min<uint64_t>(after_id, INT64_MAX)),
                   Param::Int(limit)},
                  "list places"));
  std::vector<PlaceRecord> out;
  out.reserve(r.rows());
  for (int i = 0; i < r.rows(); ++i) {
    out.push_back(ReadPlace(r, i, 0));
    out.back().descriptor = Floats(r.bytes(i, kPlaceColumnCount));
    if (with_geometry && !r.null(i, kPlaceColumnCount + 1)) {
      out.back().geometry = r.bytes(i, kPlaceColumnCount + 1);
    }
    if (with_source && !r.null(i, kPlaceColumnCount + 2)) {
      out.back().source = r.bytes(i, kPlaceColumnCount + 2);
    }
  }
  return out;
}

absl::StatusOr<StoreUsage> PostgresStore::Usage() {
  std::lock_guard<std::mutex> lock(mu_);
  StoreUsage u;
  HITPR_ASSIGN_OR_RETURN(
      Result size, main_->Exec("SELECT pg_database_size(current_database())::int8", {}, "size"));
  u.file_bytes = size.u64(0, 0);
  HITPR_ASSIGN_OR_RETURN(
      Result r,
      main_->Exec("SELECT m.name, ((SELECT COALESCE(SUM(octet_length(descriptor) + "
                  "COALESCE(octet_length(geometry), 0) + octet_length(attributes) + "
                  "octet_length(session) + octet_length(model_version) + "
                  "COALESCE(octet_length(idem_key), 0) + 8 * 11), 0) FROM hitpr_places p WHERE "
                  "p.map = m.name) + (SELECT COALESCE(SUM(octet_length(data)), 0) FROM "
                  "hitpr_sources s WHERE s.map = m.name))::int8 FROM hitpr_maps m",
                  {}, "map bytes"));
  for (int i = 0; i < r.rows(); ++i) u.map_bytes[r.bytes(i, 0)] = r.u64(i, 1);
  return u;
}

absl::StatusOr<uint64_t> PostgresStore::CountWithoutSource(const std::string& map) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec("SELECT count(*) FROM hitpr_places p WHERE p.map = $1 AND NOT EXISTS "
                            "(SELECT 1 FROM hitpr_sources s WHERE s.map = p.map AND s.id = p.id)",
                            {Param::Text(map)}, "count without source"));
  return r.u64(0, 0);
}

absl::StatusOr<uint64_t> PostgresStore::LastSequence() {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec("SELECT value::int8 FROM hitpr_meta WHERE key = 'sequence'", {},
                            "last sequence"));
  if (r.rows() != 1) return absl::DataLossError("store postgres: hitpr_meta.sequence is missing");
  return r.u64(0, 0);
}

absl::StatusOr<uint64_t> PostgresStore::ReportApplied(const std::string& replica, uint64_t applied,
                                                      std::chrono::seconds expiry) {
  std::lock_guard<std::mutex> lock(mu_);
  Session& s = *main_;
  uint64_t pruned = 0;
  absl::Status st = s.Transaction([&]() -> absl::Status {
    HITPR_RETURN_IF_ERROR(
        s.Exec("INSERT INTO hitpr_replicas(name, applied) VALUES($1, $2) ON CONFLICT(name) DO "
               "UPDATE SET applied = excluded.applied, seen_at = now()",
               {Param::Text(replica), Param::U64(applied)}, "report applied")
            .status());
    HITPR_RETURN_IF_ERROR(
        s.Exec("DELETE FROM hitpr_replicas WHERE seen_at < now() - make_interval(secs => $1)",
               {Param::Int(expiry.count())}, "expire replicas")
            .status());
    // Every change at or below the oldest applied sequence has reached every live replica;
    // replicas that start later load the tables themselves and follow from the newest change.
    HITPR_ASSIGN_OR_RETURN(
        Result floor, s.Exec("SELECT coalesce(min(applied), 0) FROM hitpr_replicas", {}, "floor"));
    const uint64_t through = floor.u64(0, 0);
    HITPR_ASSIGN_OR_RETURN(
        Result gone, s.Exec("WITH d AS (DELETE FROM hitpr_changes WHERE seq <= $1 RETURNING 1) "
                            "SELECT count(*) FROM d",
                            {Param::U64(through)}, "prune changes"));
    pruned = gone.u64(0, 0);
    return s
        .Exec(
            "INSERT INTO hitpr_meta VALUES('pruned_through', $1) ON CONFLICT(key) DO UPDATE SET "
            "value = greatest(hitpr_meta.value::int8, excluded.value::int8)::text",
            {Param::U64(through)}, "pruned through")
        .status();
  });
  HITPR_RETURN_IF_ERROR(st);
  return pruned;
}

absl::Status PostgresStore::PutIndexData(const std::string& map, const std::string& kind,
                                         const std::string& bytes) {
  std::lock_guard<std::mutex> lock(mu_);
  return main_
      ->Exec(
          "INSERT INTO hitpr_index_data(map, kind, data) VALUES($1, $2, $3) ON CONFLICT(map, "
          "kind) DO UPDATE SET data = excluded.data",
          {Param::Text(map), Param::Text(kind), Param::Bytes(bytes)}, "put index data")
      .status();
}

absl::StatusOr<std::optional<std::string>> PostgresStore::GetIndexData(const std::string& map,
                                                                       const std::string& kind) {
  std::lock_guard<std::mutex> lock(mu_);
  HITPR_ASSIGN_OR_RETURN(
      Result r, main_->Exec("SELECT data FROM hitpr_index_data WHERE map = $1 AND kind = $2",
                            {Param::Text(map), Param::Text(kind)}, "get index data"));
  if (r.rows() == 0) return std::optional<std::string>();
  return std::optional<std::string>(r.bytes(0, 0));
}

absl::StatusOr<std::vector<Change>> PostgresStore::ChangesAfter(uint64_t after,
                                                                int max_transactions) {
  std::lock_guard<std::mutex> lock(mu_);
  {
    HITPR_ASSIGN_OR_RETURN(
        Result p, main_->Exec("SELECT value::int8 FROM hitpr_meta WHERE key = 'pruned_through'", {},
                              "pruned through"));
    if (p.rows() == 1 && after < p.u64(0, 0)) {
      return absl::FailedPreconditionError(absl::StrCat(
          "store ", Describe(), ": the change feed is kept from change ", p.u64(0, 0) + 1,
          " on, and this replica has applied up to ", after,
          " only (it was not heard from for longer than the replicas' expiry); restart it: a "
          "starting replica loads the maps from the tables"));
    }
  }
  // Sequences are gap-free and visible in commit order, so a range of them is a range of
  // whole transactions. Added places and created maps come with their rows as they are now:
  // none when deleted since (a later change of the feed says so too).
  HITPR_ASSIGN_OR_RETURN(
      Result r,
      main_->Exec(
          absl::StrCat("SELECT c.seq, c.kind::int8, c.map, c.incarnation, c.place_id, ",
                       "p.id IS NOT NULL, ", kPlaceColumns,
                       ", p.descriptor, m.name IS NOT NULL, m.settings, m.created_at "
                       "FROM hitpr_changes c LEFT JOIN hitpr_places p ON c.kind = 1 AND p.map = "
                       "c.map AND p.id = c.place_id LEFT JOIN hitpr_maps m ON c.kind = 3 AND "
                       "m.name = c.map AND m.incarnation = c.incarnation WHERE c.seq > $1 AND "
                       "c.seq <= $2 ORDER BY c.seq, c.place_id"),
          {Param::U64(after), Param::U64(after + static_cast<uint64_t>(max_transactions))},
          "read changes"));
  std::vector<Change> out;
  out.reserve(r.rows());
  constexpr int kPlace = 6;
  constexpr int kMap = kPlace + kPlaceColumnCount + 1;
  for (int i = 0; i < r.rows(); ++i) {
    Change c;
    c.sequence = r.u64(i, 0);
    const int64_t kind = r.i64(i, 1);
    if (kind < 1 || kind > 4) {
      return absl::DataLossError(
          absl::StrCat("store postgres: change ", c.sequence, " has unknown kind ", kind));
    }
    c.kind = static_cast<Change::Kind>(kind);
    c.map = r.bytes(i, 2);
    c.incarnation = r.u64(i, 3);
    c.place_id = r.u64(i, 4);
    if (r.boolean(i, 5)) {
      c.place = ReadPlace(r, i, kPlace);
      c.place->descriptor = Floats(r.bytes(i, kPlace + kPlaceColumnCount));
    }
    if (r.boolean(i, kMap)) {
      MapRecord m;
      m.name = c.map;
      HITPR_ASSIGN_OR_RETURN(m.settings, DecodeSettings(r.bytes(i, kMap + 1)));
      m.created_at = r.f64(i, kMap + 2);
      m.incarnation = c.incarnation;
      c.map_record = std::move(m);
    }
    out.push_back(std::move(c));
  }
  return out;
}

absl::Status PostgresStore::WaitForChange(std::chrono::milliseconds timeout) {
  std::lock_guard<std::mutex> lock(listen_mu_);
  Session& s = *listen_;
  // A lost listening connection is not a lost store: reconnect at once, and only a failed
  // reconnect is an error. After a new LISTEN the caller looks at the feed again, since
  // notifications sent while it was not listening are gone.
  auto relisten = [&]() -> absl::Status {
    HITPR_RETURN_IF_ERROR(s.Connect());
    s.TakeFresh();
    return s.Run("LISTEN hitpr_changes", "listen");
  };
  if (!s.conn() || PQstatus(s.conn()) != CONNECTION_OK || s.TakeFresh()) return relisten();
  PGconn* c = s.conn();
  auto drain = [&] {
    bool any = false;
    while (PGnotify* n = PQnotifies(c)) {
      PQfreemem(n);
      any = true;
    }
    return any;
  };
  if (drain()) return absl::OkStatus();
  pollfd fd{PQsocket(c), POLLIN, 0};
  const int ready = poll(&fd, 1, static_cast<int>(timeout.count()));
  if (ready > 0 && (!PQconsumeInput(c) || PQstatus(c) != CONNECTION_OK)) {
    s.Reset();
    return relisten();
  }
  drain();
  return absl::OkStatus();
}

}  // namespace hitpr::server
