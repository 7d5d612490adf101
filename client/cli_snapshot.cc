#include "client/cli_snapshot.h"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/time.h"
#include "client/cli_common.h"
#include "common/sha256.h"
#include "common/snapshot_file.h"

namespace hitpr::client {

CLI::App* AddSnapshotCommands(CLI::App& app, SnapshotArgs& a) {
  auto* snap = app.add_subcommand(
      "snapshot", "Consistent online snapshots of maps: save, restore, list, delete");
  snap->require_subcommand(1);
  a.save = snap->add_subcommand("save", "Snapshot every map (or --map) and download it to --out");
  a.save->add_option("--map", a.map, "only this map");
  a.save->add_option("--out", a.out, "file to write")->required();
  a.create = snap->add_subcommand("create", "Snapshot every map (or --map), kept on the server");
  a.create->add_option("--map", a.map, "only this map");
  a.download = snap->add_subcommand("download", "Download a kept snapshot");
  a.download->add_option("id", a.id, "snapshot id (see list)")->required();
  a.download->add_option("--out", a.out, "file to write")->required();
  a.restore = snap->add_subcommand("restore",
                                   "Upload a snapshot file and restore its maps (all or nothing)");
  a.restore->add_option("file", a.file, "snapshot file")->required()->check(CLI::ExistingFile);
  a.restore->add_option("--map", a.maps, "only these maps (repeat)");
  a.restore->add_flag("--replace", a.replace,
                      "replace maps that exist (else the restore is refused)");
  a.list = snap->add_subcommand("list", "Snapshots kept on the server");
  a.list->add_flag("--json", a.json, "as JSON");
  a.remove = snap->add_subcommand("delete", "Delete a kept snapshot");
  a.remove->add_option("id", a.id, "snapshot id")->required();
  return snap;
}

absl::Status VerifySnapshotFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string head(kSnapshotHeaderBytes, '\0');
  in.read(head.data(), static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<std::size_t>(in.gcount()));
  auto h = SnapshotHeader::Decode(head, path);
  if (!h.ok()) return h.status();
  std::error_code ec;
  const uint64_t size = std::filesystem::file_size(path, ec);
  if (ec || size != h->file_bytes()) {
    return absl::DataLossError(
        absl::StrCat(path, ": ", size, " bytes; its header says ", h->file_bytes()));
  }
  Sha256 sha;
  std::string buf(1 << 20, '\0');
  while (in.read(buf.data(), static_cast<std::streamsize>(buf.size())) || in.gcount() > 0) {
    sha.Update(buf.data(), static_cast<std::size_t>(in.gcount()));
  }
  if (sha.Final() != h->sha256)
    return absl::DataLossError(absl::StrCat(path, ": SHA-256 mismatch (damaged)"));
  return absl::OkStatus();
}

namespace {

void Print(const v1::SnapshotInfo& s) {
  std::printf("%s  %s  %llu places  %.1f MiB  maps: %s  model: %s\n", s.id().c_str(),
              absl::FormatTime("%Y-%m-%d %H:%M:%S UTC",
                               absl::FromUnixSeconds(static_cast<int64_t>(s.created_at())),
                               absl::UTCTimeZone())
                  .c_str(),
              static_cast<unsigned long long>(s.places()), s.bytes() / 1048576.0,
              absl::StrJoin(s.maps(), ",").c_str(), absl::StrJoin(s.model_versions(), ",").c_str());
}

int Download(MapClient& client, const std::string& id, const std::string& out) {
  std::unique_ptr<Progress> bar;
  auto n = client.DownloadSnapshot(id, out, [&](uint64_t done, uint64_t total) {
    if (!bar) bar = std::make_unique<Progress>("download " + id, total, true);
    bar->Update(done);
  });
  if (!n.ok()) return Fail(n.status());
  if (auto s = VerifySnapshotFile(out); !s.ok()) return Fail(s);
  std::printf("wrote %s (%llu bytes, checksum verified)\n", out.c_str(),
              static_cast<unsigned long long>(*n));
  return 0;
}

}  // namespace

int RunSnapshot(MapClient& client, const SnapshotArgs& a) {
  if (*a.save || *a.create) {
    std::fprintf(stderr, "snapshot of %s...\n",
                 a.map.empty() ? "every map" : ("map '" + a.map + "'").c_str());
    auto info = client.CreateSnapshot(a.map);
    if (!info.ok()) return Fail(info.status());
    Print(*info);
    return *a.save ? Download(client, info->id(), a.out) : 0;
  }
  if (*a.download) return Download(client, a.id, a.out);
  if (*a.restore) {
    if (auto s = VerifySnapshotFile(a.file); !s.ok()) return Fail(s);
    Progress bar("restore upload", std::filesystem::file_size(a.file), true);
    auto r = client.RestoreSnapshot(a.file, a.maps, a.replace,
                                    [&](uint64_t done, uint64_t) { bar.Update(done); });
    if (!r.ok()) return Fail(r.status());
    std::printf("restored %d maps (%s), %llu places\n", r->maps_size(),
                absl::StrJoin(r->maps(), ",").c_str(),
                static_cast<unsigned long long>(r->places()));
    return 0;
  }
  if (*a.list) {
    auto l = client.ListSnapshots();
    if (!l.ok()) return Fail(l.status());
    if (a.json) {
      nlohmann::json out = nlohmann::json::array();
      for (const auto& s : l->snapshots()) {
        out.push_back({{"id", s.id()},
                       {"created_at", s.created_at()},
                       {"bytes", s.bytes()},
                       {"maps", std::vector<std::string>(s.maps().begin(), s.maps().end())},
                       {"places", s.places()},
                       {"model_versions", std::vector<std::string>(s.model_versions().begin(),
                                                                   s.model_versions().end())},
                       {"sha256", s.sha256()}});
      }
      std::printf("%s\n", out.dump().c_str());
    } else {
      for (const auto& s : l->snapshots()) Print(s);
      if (l->snapshots_size() == 0) std::printf("no snapshots\n");
    }
    return 0;
  }
  if (*a.remove) {
    if (auto s = client.DeleteSnapshot(a.id); !s.ok()) return Fail(s);
    std::printf("deleted snapshot %s\n", a.id.c_str());
    return 0;
  }
  return 2;
}

}  // namespace hitpr::client
