#pragma once

// A throwaway PostgreSQL server for tests: initdb in a temporary folder (as the `postgres`
// user when the tests run as root, since initdb refuses root), a free port on 127.0.0.1,
// stopped and removed at the end. Tests skip only when no PostgreSQL server binaries are
// installed (scripts/install-deps.sh installs them).

#include <pwd.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "tests/process_util.h"
#include "tests/test_support.h"

namespace hitpr::server::testing {

class TestPostgres {
 public:
  // The directory holding initdb and pg_ctl, or empty when PostgreSQL is not installed.
  static std::string BinDir() {
    namespace fs = std::filesystem;
    std::error_code ec;
    const fs::path root = "/usr/lib/postgresql";
    std::string best;
    if (!fs::is_directory(root, ec)) return "";
    for (const auto& e : fs::directory_iterator(root, ec)) {
      const fs::path bin = e.path() / "bin";
      if (fs::exists(bin / "initdb", ec) && fs::exists(bin / "pg_ctl", ec) && bin.string() > best) {
        best = bin.string();
      }
    }
    return best;
  }

  // Starts a new cluster; ok() says whether it runs (error() says why not).
  explicit TestPostgres(const std::string& name) {
    bin_ = BinDir();
    if (bin_.empty()) {
      error_ = "PostgreSQL is not installed (no /usr/lib/postgresql/*/bin/initdb)";
      return;
    }
    dir_ = hitpr::testing::TempDir("pg_" + name);
    port_ = hitpr::testing::FreePort();
    if (::geteuid() == 0) {
      const passwd* pw = ::getpwnam("postgres");
      if (!pw) {
        error_ = "running as root and there is no 'postgres' user to run initdb as";
        return;
      }
      as_ = "runuser -u postgres -- ";
      // The folder (and the ones above it) must be reachable for that user.
      std::filesystem::permissions(dir_, std::filesystem::perms::all);
      if (::chown(dir_.c_str(), pw->pw_uid, pw->pw_gid) != 0) {
        error_ = "cannot chown " + dir_ + " to postgres";
        return;
      }
    }
    if (Sh(as_ + bin_ + "/initdb -D " + dir_ + "/db -A trust -U hitpr -E UTF8 --no-sync > " + dir_ +
           "/initdb.log 2>&1") != 0) {
      error_ = "initdb failed: " + Read(dir_ + "/initdb.log");
      return;
    }
    if (!Start()) error_ = "pg_ctl start failed: " + Read(dir_ + "/pg.log");
  }

  ~TestPostgres() {
    if (!dir_.empty() && !bin_.empty()) {
      Sh(as_ + bin_ + "/pg_ctl -D " + dir_ + "/db -m immediate -w stop > /dev/null 2>&1");
      std::error_code ec;
      std::filesystem::remove_all(dir_, ec);
    }
  }

  bool ok() const { return error_.empty(); }
  const std::string& error() const { return error_; }
  int port() const { return port_; }
  // A URL with a password (trust authentication ignores it), so that tests can check that it
  // never shows.
  std::string url() const {
    return "postgresql://hitpr:s3cret-pass@127.0.0.1:" + std::to_string(port_) + "/postgres";
  }

  bool Start() {
    // fsync off: the tests exercise hitpr's protocol, not PostgreSQL's own durability.
    return Sh(as_ + bin_ + "/pg_ctl -D " + dir_ + "/db -l " + dir_ + "/pg.log -w -t 60 -o \"-p " +
              std::to_string(port_) + " -k " + dir_ +
              " -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50\" start "
              "> /dev/null 2>&1") == 0;
  }
  bool Stop() {
    return Sh(as_ + bin_ + "/pg_ctl -D " + dir_ + "/db -m fast -w stop > /dev/null 2>&1") == 0;
  }

 private:
  static int Sh(const std::string& cmd) { return std::system(cmd.c_str()); }
  static std::string Read(const std::string& path) {
    std::ifstream in(path);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }
  std::string bin_, dir_, as_, error_;
  int port_ = 0;
};

}  // namespace hitpr::server::testing
