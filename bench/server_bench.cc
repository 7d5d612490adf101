// Server benchmarks (not tests):
//   hitpr-server-bench latency [--config lite] [--places 1000] [--queries 50]
//       end-to-end QueryPlace through gRPC on loopback against the in-process descriptor +
//       search time for the same clouds
//   hitpr-server-bench search [--dim 1024] [--sizes 10000,100000] [--queries 200]
//       search latency per index type (flat, ivf, hnsw) and ANN recall@10 against exact
//   hitpr-server-bench search --descriptors FILE.npy [--fill-to 100000] [--queries 200]
//       [--exclude-recent 50] [--variants auto,ivf16,ivf32]
//       the same on real descriptors (hitpr-model embed of one sequence, frame order): the
//       queries are frames of the second half, held out of the map, each searching the places
//       at least --exclude-recent frames older (a loop-closure query: not the last few
//       frames; -1: no filter); --fill-to adds noisy copies of the other frames until the map
//       holds that many places, each stamped with a random frame time (other drives through
//       the same streets, at other times)
//   hitpr-server-bench ivf-scan [--descriptors F.npy] [--places 1000000] [--nlist 4000]
//       [--nprobe 16] [--queries 200]
//       FAISS's own search of an IVF map's 8-bit codes against the project's scan
//       (server/ivf_scan.h) on the same index, alternately query by query (noisy copies of
//       F.npy's rows; random unit vectors of --dim without it)
//   hitpr-server-bench lifecycle [--config lite] [--places 100000] [--geometry-points 4000]
//       [--source-points 4096] [--repeats 3]
//       online snapshot, restore (into a second store) and their rates for a map of that many
//       places, each with a descriptor of the model's size, that much stored geometry and a
//       model source of that many points
//   hitpr-server-bench reembed [--config lite] [--places 1000] [--repeats 3]
//       ReembedMap's rate (places/s, from the job's start to the switch) against the model's
//       own throughput on the same clouds (DescriptorExtractor::Extract in full batches),
//       measured alternately; each repeat moves the map to the other of two models
//   hitpr-server-bench replicas --store postgresql://... [--config lite | --checkpoint default]
//       [--places 100000] [--geometry-points 4000] [--samples 500] [--repeats 3]
//       two replicas (in-process MapCores) over one PostgreSQL: a replica joining after the
//       map was filled (an empty data_dir each time), from its start to ready; and the time
//       from an ack on one replica to
//       the write being applied on the other (p50, p99), idle and under ingest
//       (scripts/replica-bench.sh runs it on a throwaway PostgreSQL)
//   hitpr-server-bench scale [--places 100000] [--checkpoint default] [--descriptors F.npy]
//       [--queries 200] [--scans DIR] [--pipeline bev-disc] [--skip-snapshot] [--pca-dim 0]
//       [--switch-retrains]
//       one map of that many places of the model's descriptor (real rows of F.npy, each place
//       one of them plus noise; random unit vectors without it), each with the packed geometry
//       and model source that a cloud ingest keeps, of one of 200 scans of DIR (synthetic
//       street scans without it) through the pipeline: the ingest rate (by descriptor, so the
//       store's and index's cost, not the model's) over the first and the last tenth, resident
//       memory (steady after the fill, and the process's peak), bytes per place on disk, search p50
//       / p99 of single queries (a stored place's descriptor plus noise) with their top-1 against
//       exact search, the time from a restart to the map answering, a re-embedding's switch
//       (the index built again beside the serving one: its time and resident peak, queries
//       answered meanwhile, and the longest a write waited; --switch-retrains: trained anew
//       first, from the stored descriptors, as a re-embedding does from its staged ones), and
//       snapshot and restore times. One size per run, so that the peak is that size's.
// Medians over the repeats; everything runs in one process, side by side.

#include <faiss/IndexFlat.h>
#include <faiss/IndexScalarQuantizer.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "common/npy.h"
#include "common/runtime.h"
#include "common/strings.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "model/descriptor_extractor.h"
#include "pointcloud/geometry.h"
#include "pointcloud/io.h"
#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"
#include "server/grpc/server.h"
#include "server/index.h"
#include "server/ivf_scan.h"

namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}
double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}
double Pct(std::vector<double> v, double p) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[std::min(v.size() - 1, static_cast<std::size_t>(p * v.size()))];
}

std::vector<float> RandomUnit(std::size_t n, int d, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> g;
  std::vector<float> v(n * d);
  for (std::size_t i = 0; i < n; ++i) {
    double norm = 0;
    for (int j = 0; j < d; ++j) norm += std::pow(v[i * d + j] = g(rng), 2);
    for (int j = 0; j < d; ++j) v[i * d + j] /= static_cast<float>(std::sqrt(norm));
  }
  return v;
}

hitpr::PointCloud ModelInput(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  hitpr::PointCloud c;
  for (int i = 0; i < n; ++i) c.Add(u(rng), u(rng), 0.2f * u(rng));
  return c;
}

int Latency(const std::string& config, int places, int queries) {
  using namespace hitpr::server;
  ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.core.data_dir = "/tmp/hitpr-bench-" + std::to_string(getpid());
  c.core.model.config = config;
  c.core.model.device = "cpu";
  auto server = HitprServer::Start(c);
  if (!server.ok() || !(*server)->WaitReady().ok()) {
    std::fprintf(stderr, "server failed to start\n");
    return 1;
  }
  MapCore* core = (*server)->core();
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string((*server)->port()),
                                     grpc::InsecureChannelCredentials());
  auto stub = hitpr::v1::MapServer::NewStub(channel);
  (void)core->CreateMap("bench", MapSettings{});
  const int dim = core->descriptor_dim();
  const int points = 4096;
  // Fill the map with random descriptors (the model's cost is measured on queries).
  auto vecs = RandomUnit(places, dim, 1);
  std::vector<PlaceInput> batch;
  for (int i = 0; i < places; ++i) {
    PlaceInput p;
    p.descriptor.assign(vecs.begin() + static_cast<std::ptrdiff_t>(i) * dim,
                        vecs.begin() + static_cast<std::ptrdiff_t>(i + 1) * dim);
    p.session = "s";
    batch.push_back(std::move(p));
    if (batch.size() == 500 || i + 1 == places) {
      (void)core->AddPlaces("bench", std::move(batch), Clock::now() + std::chrono::minutes(5));
      batch.clear();
    }
  }
  std::vector<double> e2e, inproc;
  for (int q = 0; q < queries + 2; ++q) {
    hitpr::PointCloud cloud = ModelInput(points, 100 + q);
    hitpr::v1::QueryPlaceRequest req;
    req.set_map("bench");
    req.set_k(10);
    auto* w = req.mutable_cloud();
    w->set_layout(hitpr::v1::PointCloud::XYZ);
    w->set_num_points(points);
    w->set_data(
        std::string(reinterpret_cast<const char*>(cloud.xyz().data()), cloud.xyz().size() * 4));
    // In-process: the core's own query path (preprocessing skipped: model input).
    const auto t0 = Clock::now();
    auto m = core->Query("bench", CloudInput{cloud, false}, 10, {},
                         Clock::now() + std::chrono::minutes(1));
    const auto t1 = Clock::now();
    hitpr::v1::QueryPlaceResponse resp;
    grpc::ClientContext ctx;
    auto s = stub->QueryPlace(&ctx, req, &resp);
    const auto t2 = Clock::now();
    if (!m.ok() || !s.ok()) {
      std::fprintf(stderr, "query failed\n");
      return 1;
    }
    if (q < 2) continue;  // warm-up
    inproc.push_back(Ms(t0, t1));
    e2e.push_back(Ms(t1, t2));
  }
  std::printf("config %s, %d places (dim %d), %d queries of %d points, k 10\n", config.c_str(),
              places, dim, queries, points);
  std::printf("  in-process descriptor + search: median %.2f ms, p90 %.2f ms\n", Median(inproc),
              Pct(inproc, 0.9));
  std::printf("  gRPC QueryPlace on loopback:    median %.2f ms, p90 %.2f ms (overhead %.2f ms)\n",
              Median(e2e), Pct(e2e, 0.9), Median(e2e) - Median(inproc));
  (*server)->Shutdown();
  std::filesystem::remove_all(c.core.data_dir);
  return 0;
}

int Search(int dim, const std::vector<int>& sizes, int queries) {
  using namespace hitpr::server;
  for (int n : sizes) {
    auto base = RandomUnit(n, dim, 7);
    // Queries near stored vectors (a revisit: the stored vector is the exact top-1). Beyond
    // it, random 1024-d vectors are all about equally far, so recall@10 against the exact
    // top-10 mostly measures ties; the top-1 agreement is the figure that matters here.
    auto noise = RandomUnit(queries, dim, 8);
    std::vector<float> qs(static_cast<std::size_t>(queries) * dim);
    for (int q = 0; q < queries; ++q) {
      double norm = 0;
      const std::size_t src = static_cast<std::size_t>((q * 7919) % n) * dim;
      for (int j = 0; j < dim; ++j)
        norm += std::pow(qs[q * dim + j] = base[src + j] + 0.5f * noise[q * dim + j], 2);
      for (int j = 0; j < dim; ++j) qs[q * dim + j] /= static_cast<float>(std::sqrt(norm));
    }
    std::vector<uint64_t> ids(n);
    std::vector<IndexedMeta> meta(n);
    for (int i = 0; i < n; ++i) ids[i] = i + 1;
    std::vector<std::vector<uint64_t>> exact(queries);
    struct Variant {
      const char* type;
      int nprobe;
    };
    for (Variant v : {Variant{"flat", 0}, Variant{"auto", 0}, Variant{"ivf", 16},
                      Variant{"ivf", 64}, Variant{"hnsw", 0}}) {
      const char* type = v.type;
      if (std::string(type) == "hnsw" && n > 20000) {
        std::printf(
            "dim %d, %d places, hnsw: skipped (an M 32 build did not finish in 35 CPU-minutes at "
            "100 k)\n",
            dim, n);
        continue;
      }
      MapSettings s;
      s.index_type = *ParseIndexType(type, "index type");
      if (v.nprobe) s.ivf_nprobe = v.nprobe;
      auto index = MapIndex::Create(dim, s);
      const auto b0 = Clock::now();
      (void)(*index)->Add(ids, base.data(), meta);
      const double build_s = Ms(b0, Clock::now()) / 1000;
      std::vector<double> lat;
      int hit = 0, top1 = 0;
      for (int q = 0; q < queries; ++q) {
        const auto t0 = Clock::now();
        auto r = (*index)->Search(&qs[q * dim], 10, {});
        lat.push_back(Ms(t0, Clock::now()));
        std::vector<uint64_t> got;
        for (auto& h : *r) got.push_back(h.first);
        if (std::string(type) == "flat") {
          exact[q] = got;
        } else {
          for (uint64_t id : got) hit += std::count(exact[q].begin(), exact[q].end(), id);
          top1 += !got.empty() && !exact[q].empty() && got[0] == exact[q][0];
        }
      }
      std::printf("dim %d, %d places, %-4s%s: build %.1f s, search median %.3f ms, p90 %.3f ms",
                  dim, n, type, v.nprobe ? (" nprobe " + std::to_string(v.nprobe)).c_str() : "",
                  build_s, Median(lat), Pct(lat, 0.9));
      if (std::string(type) != "flat") {
        std::printf(", top-1 = exact top-1: %.3f, recall@10 vs exact top-10: %.3f",
                    static_cast<double>(top1) / queries, hit / (10.0 * queries));
      }
      std::printf("\n");
      std::fflush(stdout);
    }
  }
  return 0;
}

// Search latency and top-1 agreement with exact search on real descriptors (see the top).
int SearchReal(const std::string& path, int fill_to, int queries, int exclude_recent,
               const std::vector<std::string>& variants) {
  using namespace hitpr::server;
  auto bytes = hitpr::ReadFileToString(path);
  if (!bytes.ok()) {
    std::fprintf(stderr, "%s\n", std::string(bytes.status().message()).c_str());
    return 1;
  }
  auto m = hitpr::DecodeNpy(*bytes, path);
  if (!m.ok()) {
    std::fprintf(stderr, "%s\n", std::string(m.status().message()).c_str());
    return 1;
  }
  const int n = m->rows, d = m->cols;
  if (n < 4 || queries < 1 || queries > n / 2) {
    std::fprintf(stderr, "%s: %d rows; need at least 4 and --queries at most half of them\n",
                 path.c_str(), n);
    return 1;
  }
  std::vector<char> is_query(n, 0);
  std::vector<int> qrows;
  for (int q = 0; q < queries; ++q) {
    const int r = n / 2 + static_cast<int>(static_cast<int64_t>(q) * (n - n / 2) / queries);
    is_query[r] = 1;
    qrows.push_back(r);
  }
  std::vector<uint64_t> ids;
  std::vector<IndexedMeta> meta;
  std::vector<float> base;
  std::vector<int> source;  // real rows that are in the map
  for (int r = 0; r < n; ++r) {
    if (is_query[r]) continue;
    source.push_back(r);
    base.insert(base.end(), m->values.begin() + static_cast<std::ptrdiff_t>(r) * d,
                m->values.begin() + static_cast<std::ptrdiff_t>(r + 1) * d);
    ids.push_back(ids.size() + 1);
    meta.push_back({"real", static_cast<double>(r)});
  }
  // Fillers: a real row plus noise of about a tenth of the descriptor's norm, renormalised.
  std::mt19937_64 rng(5);
  std::normal_distribution<float> g(0.f, 0.1f / std::sqrt(static_cast<float>(d)));
  std::uniform_int_distribution<std::size_t> any(0, source.size() - 1);
  while (static_cast<int>(ids.size()) < fill_to) {
    const int r = source[any(rng)];
    std::vector<float> v(m->values.begin() + static_cast<std::ptrdiff_t>(r) * d,
                         m->values.begin() + static_cast<std::ptrdiff_t>(r + 1) * d);
    double norm = 0;
    for (float& x : v) norm += std::pow(x += g(rng), 2);
    for (float& x : v) x /= static_cast<float>(std::sqrt(norm));
    base.insert(base.end(), v.begin(), v.end());
    ids.push_back(ids.size() + 1);
    meta.push_back(
        {"filler", static_cast<double>(std::uniform_int_distribution<int>(0, n - 1)(rng))});
  }
  std::printf(
      "%s: %d frames of %d-d, %d queries held out, map of %zu places (%zu real), %s\n",
      path.c_str(), n, d, queries, ids.size(), source.size(),
      exclude_recent >= 0
          ? ("each query skipping the last " + std::to_string(exclude_recent) + " frames").c_str()
          : "no filter");
  std::vector<uint64_t> exact(queries, 0);
  struct Variant {
    const char* type;
    int nprobe;
  };
  const std::vector<std::pair<std::string, Variant>> all = {{"flat", Variant{"flat", 0}},
                                                            {"auto", Variant{"auto", 0}},
                                                            {"ivf16", Variant{"ivf", 16}},
                                                            {"ivf32", Variant{"ivf", 32}}};
  for (const auto& [name, v] : all) {
    // flat always runs first: it is what the others are compared with.
    if (name != "flat" && std::find(variants.begin(), variants.end(), name) == variants.end()) {
      continue;
    }
    MapSettings s;
    s.index_type = *ParseIndexType(v.type, "index type");
    if (v.nprobe) s.ivf_nprobe = v.nprobe;
    auto index = MapIndex::Create(d, s);
    const auto b0 = Clock::now();
    if (!index.ok() || !(*index)->Add(ids, base.data(), meta).ok()) return 1;
    const double build_s = Ms(b0, Clock::now()) / 1000;
    std::vector<double> lat;
    int same = 0;
    for (int q = 0; q < queries; ++q) {
      QueryFilter f;
      if (exclude_recent >= 0) f.max_timestamp = static_cast<double>(qrows[q] - exclude_recent);
      const float* query = m->values.data() + static_cast<std::ptrdiff_t>(qrows[q]) * d;
      const auto t0 = Clock::now();
      auto r = (*index)->Search(query, 1, f);
      lat.push_back(Ms(t0, Clock::now()));
      const uint64_t top = r.ok() && !r->empty() ? (*r)[0].first : 0;
      if (std::string(v.type) == "flat") exact[q] = top;
      same += top == exact[q];
    }
    std::printf(
        "%zu places, %-4s%s (searched %s): build %.1f s, search median %.3f ms, p99 %.3f ms, "
        "top-1 = exact top-1 on %d/%d queries (%.1f %%), index %.0f MiB\n",
        ids.size(), v.type, v.nprobe ? (" nprobe " + std::to_string(v.nprobe)).c_str() : "",
        (*index)->search_kind().c_str(), build_s, Median(lat), Pct(lat, 0.99), same, queries,
        100.0 * same / queries, (*index)->memory_bytes() / 1048576.0);
    std::fflush(stdout);
  }
  return 0;
}

// FAISS's own IVF search against the project's scan (server/ivf_scan.h) on one index built as
// index.cc builds an IVF map's (8-bit codes by residual, inner product), alternately query by
// query: latency of each, their ratio, and whether they return the same top-20.
int IvfScanBench(const std::string& path, int places, int dim, int nlist, int nprobe, int queries) {
  std::vector<float> rows;  // the real rows the places are noisy copies of (or none)
  int n_rows = 0;
  if (!path.empty()) {
    auto m = hitpr::ReadNpyFile(path, "--descriptors", 1);
    if (!m.ok()) {
      std::fprintf(stderr, "%s\n", std::string(m.status().message()).c_str());
      return 1;
    }
    rows = std::move(m->values);
    n_rows = m->rows;
    dim = m->cols;
  }
  if (nlist < 1 || nprobe < 1 || places < nlist * 39 || queries < 1) {
    std::fprintf(stderr, "need --places at least 39 x --nlist, and positive sizes\n");
    return 1;
  }
  // A real row plus noise of a tenth of its norm (random unit vectors without --descriptors).
  auto make = [&](std::size_t count, uint64_t seed) {
    if (rows.empty()) return RandomUnit(count, dim, seed);
    std::mt19937_64 rng(seed);
    std::normal_distribution<float> g(0.f, 0.1f / std::sqrt(static_cast<float>(dim)));
    std::vector<float> out(count * dim);
    for (std::size_t i = 0; i < count; ++i) {
      const float* r = rows.data() + (rng() % n_rows) * dim;
      float* v = out.data() + i * dim;
      double norm = 0;
      for (int j = 0; j < dim; ++j) norm += std::pow(v[j] = r[j] + g(rng), 2);
      for (int j = 0; j < dim; ++j) v[j] /= static_cast<float>(std::sqrt(norm));
    }
    return out;
  };
  const auto base = make(places, 11);
  const auto qs = make(queries, 12);
  auto* quantizer = new faiss::IndexFlatIP(dim);
  faiss::IndexIVFScalarQuantizer ivf(quantizer, dim, nlist, faiss::ScalarQuantizer::QT_8bit,
                                     faiss::METRIC_INNER_PRODUCT);
  ivf.own_fields = true;
  const auto t0 = Clock::now();
  const int train_n = std::min(places, nlist * 39);
  std::vector<float> sample(static_cast<std::size_t>(train_n) * dim);
  for (int i = 0; i < train_n; ++i) {
    std::copy_n(base.data() + static_cast<std::size_t>(i) * places / train_n * dim, dim,
                sample.data() + static_cast<std::size_t>(i) * dim);
  }
  ivf.train(train_n, sample.data());
  ivf.add(places, base.data());
  ivf.nprobe = nprobe;
  std::printf("%d places of %d-d%s, %d lists, %d probed: built in %.0f s\n", places, dim,
              rows.empty() ? " (random)" : " (noisy copies of real rows)", nlist, nprobe,
              Ms(t0, Clock::now()) / 1e3);
  constexpr int k = 20;
  std::vector<double> theirs, ours;
  int same = 0, same_top1 = 0;
  float max_gap = 0;
  for (int q = 0; q < queries; ++q) {
    const float* query = qs.data() + static_cast<std::size_t>(q) * dim;
    std::vector<float> fd(k), md(k);
    std::vector<faiss::Index::idx_t> fl(k), ml(k);
    const auto a = Clock::now();
    ivf.search(1, query, k, fd.data(), fl.data());
    const auto b = Clock::now();
    hitpr::server::ScanIvf(ivf, query, k, {}, md.data(), ml.data());
    const auto c = Clock::now();
    theirs.push_back(Ms(a, b));
    ours.push_back(Ms(b, c));
    same += fl == ml;
    same_top1 += fl[0] == ml[0];
    // Where the lists differ, by how much the scores at each rank do (near-ties swapped by
    // float rounding differ by little).
    for (int i = 0; i < k; ++i) max_gap = std::max(max_gap, std::abs(fd[i] - md[i]));
  }
  std::printf(
      "FAISS search median %.3f ms (p99 %.3f), ScanIvf median %.3f ms (p99 %.3f), ratio of "
      "medians %.2f; the same top-1 on %d/%d queries, the same top-%d on %d; the scores at "
      "each rank within %.2g\n",
      Median(theirs), Pct(theirs, 0.99), Median(ours), Pct(ours, 0.99),
      Median(theirs) / Median(ours), same_top1, queries, k, same, static_cast<double>(max_gap));
  return 0;
}

// Adds `places` places by descriptor to map "m" (groups of 500), each with that much stored
// geometry and a model source of that many points (0: none). False (printed) on a failure.
bool FillMap(hitpr::server::MapCore& core, int places, int geometry_points, int source_points,
             uint64_t* sequence = nullptr) {
  using namespace hitpr::server;
  const int dim = core.descriptor_dim();
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<float> u(-40.f, 40.f);
  for (int done = 0; done < places;) {
    const int n = std::min(500, places - done);
    auto vecs = RandomUnit(n, dim, 1000 + done);
    std::vector<PlaceInput> batch(n);
    for (int i = 0; i < n; ++i) {
      batch[i].descriptor.assign(vecs.begin() + static_cast<std::ptrdiff_t>(i) * dim,
                                 vecs.begin() + static_cast<std::ptrdiff_t>(i + 1) * dim);
      hitpr::PointCloud g;
      for (int k = 0; k < geometry_points; ++k) g.Add(u(rng), u(rng), 0.05f * u(rng));
      batch[i].geometry = hitpr::pointcloud::EncodeGeometry(g);
      if (source_points > 0) {  // what a place ingested from a cloud keeps to re-embed from
        hitpr::PointCloud src;
        for (int k = 0; k < source_points; ++k) src.Add(u(rng), u(rng), 0.05f * u(rng));
        batch[i].source = hitpr::pointcloud::EncodeModelSource(src, false);
      }
      batch[i].session = "s";
      batch[i].timestamp = done + i;
    }
    auto r =
        core.AddPlaces("m", std::move(batch), Clock::now() + std::chrono::minutes(5), sequence);
    if (!r.ok()) {
      std::fprintf(stderr, "fill: %s\n", r.status().ToString().c_str());
      return false;
    }
    done += n;
  }
  return true;
}

// VmRSS and VmHWM of this process, MiB.
std::pair<double, double> ResidentMiB() {
  auto text = hitpr::ReadFileToString("/proc/self/status");
  double rss = 0, hwm = 0;
  if (!text.ok()) return {0, 0};
  for (const std::string& key : {std::string("VmRSS:"), std::string("VmHWM:")}) {
    const auto at = text->find(key);
    if (at == std::string::npos) continue;
    const double kb = std::atof(text->c_str() + at + key.size());
    (key == "VmRSS:" ? rss : hwm) = kb / 1024;
  }
  return {rss, hwm};
}

uint64_t DiskBytes(const std::string& dir) {
  uint64_t total = 0;
  std::error_code ec;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir, ec)) {
    if (e.is_regular_file(ec)) total += e.file_size(ec);
  }
  return total;
}

}  // namespace

// What a place keeps besides its descriptor, as a cloud ingest keeps it: the packed model
// source and geometry of up to `limit` scans of `dir` (raw KITTI .bin / .pcd, sorted by name)
// through `pipeline`, or of synthetic street scans without a folder.
struct StoredPayload {
  std::string source, geometry;
};
std::vector<StoredPayload> PayloadPool(const std::string& dir, const std::string& pipeline_name,
                                       int limit) {
  namespace pc = hitpr::pointcloud;
  std::vector<StoredPayload> pool;
  auto pipeline = pc::NamedPipeline(pipeline_name);
  if (!pipeline.ok()) {
    std::fprintf(stderr, "%s\n", pipeline.status().ToString().c_str());
    return pool;
  }
  std::vector<hitpr::PointCloud> scans;
  if (!dir.empty()) {
    std::vector<std::string> files;
    for (const auto& e : std::filesystem::directory_iterator(dir)) {
      if (e.is_regular_file()) files.push_back(e.path().string());
    }
    std::sort(files.begin(), files.end());
    for (const std::string& f : files) {
      if (static_cast<int>(scans.size()) >= limit) break;
      auto c = pc::ReadCloud(f);
      if (c.ok()) scans.push_back(std::move(*c));
    }
  } else {
    const pc::SyntheticScene scene = pc::MakeStreetScene(pc::SceneOptions{});
    for (int i = 0; i < limit; ++i) {
      pc::LidarOptions lidar;
      lidar.seed = static_cast<uint64_t>(i) + 1;
      scans.push_back(pc::ScanScene(scene, 5.f + 1.5f * i, 0.f, 0.1f * i, lidar));
    }
  }
  for (const hitpr::PointCloud& scan : scans) {
    hitpr::PointCloud metric, resampled;
    if (!pc::Preprocess(scan, *pipeline, &metric, nullptr, &resampled).ok()) continue;
    pool.push_back(
        {pc::PackModelSource(resampled, false), pc::PackGeometry(pc::MakeGeometry(metric))});
  }
  return pool;
}

int Scale(const std::string& checkpoint, int places, const std::string& npy, int queries,
          const std::string& scans, const std::string& pipeline, bool skip_snapshot, int pca_dim,
          bool switch_retrains) {
  using namespace hitpr::server;
  const std::string root = "/tmp/hitpr-bench-scale-" + std::to_string(getpid());
  auto options = [&](const std::string& dir) {
    CoreOptions o;
    o.data_dir = root + "/" + dir;
    o.model.checkpoint =
        checkpoint == "default" ? hitpr::model::DefaultCheckpointPath() : checkpoint;
    o.model.device = "cpu";
    return o;
  };
  auto core = MapCore::Create(options("a"));
  if (!core.ok()) {
    std::fprintf(stderr, "%s\n", core.status().ToString().c_str());
    return 1;
  }
  const int dim = (*core)->descriptor_dim();
  // The descriptor pool: real rows, or random unit vectors.
  std::vector<float> pool;
  int pool_rows = 1000;
  if (!npy.empty()) {
    auto bytes = hitpr::ReadFileToString(npy);
    auto m = bytes.ok() ? hitpr::DecodeNpy(*bytes, npy)
                        : absl::StatusOr<hitpr::NpyMatrix>(bytes.status());
    if (!m.ok() || m->cols != dim) {
      std::fprintf(stderr, "%s: %s\n", npy.c_str(),
                   m.ok() ? ("has " + std::to_string(m->cols) +
                             " columns; the model's descriptor has " + std::to_string(dim))
                                .c_str()
                          : std::string(m.status().message()).c_str());
      return 1;
    }
    pool = std::move(m->values);
    pool_rows = m->rows;
  } else {
    pool = RandomUnit(pool_rows, dim, 3);
  }
  // Place i (0-based): pool row (i * 7919) mod rows, plus noise of a tenth of its norm.
  auto descriptor = [&](int i, float noise, uint64_t salt) {
    const int r = static_cast<int>((static_cast<int64_t>(i) * 7919) % pool_rows);
    std::vector<float> v(pool.begin() + static_cast<std::ptrdiff_t>(r) * dim,
                         pool.begin() + static_cast<std::ptrdiff_t>(r + 1) * dim);
    std::mt19937_64 rng(static_cast<uint64_t>(i) * 1000003ULL + salt);
    std::normal_distribution<float> g(0.f, noise / std::sqrt(static_cast<float>(dim)));
    double norm = 0;
    for (float& x : v) norm += std::pow(x += g(rng), 2);
    for (float& x : v) x /= static_cast<float>(std::sqrt(norm));
    return v;
  };
  const std::vector<StoredPayload> payloads = PayloadPool(scans, pipeline, 200);
  if (payloads.empty()) {
    std::fprintf(stderr, "scale: no scan of %s went through pipeline %s\n",
                 scans.empty() ? "the synthetic street" : scans.c_str(), pipeline.c_str());
    return 1;
  }
  double payload_bytes = 0;
  for (const StoredPayload& p : payloads) payload_bytes += p.source.size() + p.geometry.size();
  payload_bytes /= payloads.size();
  MapSettings settings;
  if (auto p = ParsePipeline(pipeline, "--pipeline"); p.ok()) settings.pipeline = *p;
  settings.pca_dim = pca_dim;
  (void)(*core)->CreateMap("m", settings);
  const double rss0 = ResidentMiB().first;
  std::vector<double> group_rate;  // places/s of each group of 500
  const auto t_fill = Clock::now();
  for (int done = 0; done < places;) {
    const int n = std::min(500, places - done);
    std::vector<PlaceInput> batch(n);
    for (int i = 0; i < n; ++i) {
      batch[i].descriptor = descriptor(done + i, 0.1f, 1);
      const StoredPayload& payload = payloads[(done + i) % payloads.size()];
      batch[i].geometry = payload.geometry;
      batch[i].source = payload.source;
      batch[i].session = "s";
      batch[i].timestamp = done + i;
    }
    const auto t0 = Clock::now();
    auto r = (*core)->AddPlaces("m", std::move(batch), Clock::now() + std::chrono::minutes(5));
    if (!r.ok()) {
      std::fprintf(stderr, "fill: %s\n", r.status().ToString().c_str());
      return 1;
    }
    group_rate.push_back(n / (Ms(t0, Clock::now()) / 1e3));
    done += n;
    if (done % 20000 == 0 || done == places) {
      std::fprintf(stderr, "\rfill %d/%d", done, places);
    }
  }
  std::fprintf(stderr, "\n");
  const double fill_s = Ms(t_fill, Clock::now()) / 1e3;
  const std::size_t tenth = std::max<std::size_t>(1, group_rate.size() / 10);
  const double first_rate =
      Median(std::vector<double>(group_rate.begin(), group_rate.begin() + tenth));
  const double last_rate = Median(std::vector<double>(group_rate.end() - tenth, group_rate.end()));
  // Queries: stored places' descriptors plus a little noise; their exact top-1 by brute force.
  std::vector<std::vector<float>> qs;
  std::vector<int> made_from;
  for (int q = 0; q < queries; ++q) {
    made_from.push_back(static_cast<int>(static_cast<int64_t>(q) * places / queries));
    qs.push_back(descriptor(made_from.back(), 0.1f, 99));
  }
  std::vector<double> lat;
  std::vector<uint64_t> got(queries, 0);
  for (int rep = 0; rep < 2; ++rep) {  // the first pass warms the index's pages
    lat.clear();
    for (int q = 0; q < queries; ++q) {
      const auto t0 = Clock::now();
      auto m = (*core)->QueryByDescriptor("m", qs[q], 1, {});
      lat.push_back(Ms(t0, Clock::now()));
      if (m.ok() && !m->empty()) got[q] = (*m)[0].place.id;
    }
  }
  const auto [rss1, hwm1] = ResidentMiB();
  std::string search_kind = "?";
  double index_mib = 0;
  for (const MapStats& s : (*core)->Stats().maps) {
    if (s.name == "m") {
      search_kind = s.search;
      index_mib = s.index_bytes / 1048576.0;
    }
  }
  const uint64_t disk = DiskBytes(root + "/a");
  const uint64_t index_disk = DiskBytes(root + "/a/index");  // the exact copy's file, the training
  std::vector<double> best(queries, 1e30);
  std::vector<uint64_t> exact(queries, 0);
  for (int i = 0; i < places; ++i) {
    const std::vector<float> v = descriptor(i, 0.1f, 1);
    for (int q = 0; q < queries; ++q) {
      double s = 0;
      for (int k = 0; k < dim; ++k) s += (v[k] - qs[q][k]) * (v[k] - qs[q][k]);
      if (s < best[q]) {
        best[q] = s;
        exact[q] = static_cast<uint64_t>(i) + 1;  // ids from 1, in fill order
      }
    }
  }
  int same = 0, own = 0;
  for (int q = 0; q < queries; ++q) {
    same += got[q] == exact[q];
    own += got[q] == static_cast<uint64_t>(made_from[q]) + 1;
  }
  // A restart: from MapCore::Create to the map answering.
  core->reset();
  const auto t_start = Clock::now();
  auto again = MapCore::Create(options("a"));
  if (!again.ok()) {
    std::fprintf(stderr, "restart: %s\n", again.status().ToString().c_str());
    return 1;
  }
  while (!(*again)->QueryByDescriptor("m", qs[0], 1, {}).ok()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const double start_s = Ms(t_start, Clock::now()) / 1e3;
  // The restarted map: its memory, and the same queries again.
  const double rss_restarted = ResidentMiB().first;
  std::vector<double> lat2;
  int same2 = 0;
  for (int rep = 0; rep < 2; ++rep) {
    lat2.clear();
    same2 = 0;
    for (int q = 0; q < queries; ++q) {
      const auto t0 = Clock::now();
      auto m = (*again)->QueryByDescriptor("m", qs[q], 1, {});
      lat2.push_back(Ms(t0, Clock::now()));
      same2 += m.ok() && !m->empty() && (*m)[0].place.id == exact[q];
    }
  }
  // A re-embedding's switch: the map's index built again from the store beside the one that
  // serves (RebuildMap runs the switch's own LoadMap), with queries going on from another
  // thread; the peak is the process's high-water mark over the switch alone (reset through
  // /proc/self/clear_refs).
  // --switch-retrains: trained anew, as a re-embedding to another model is (no training is
  // kept for a model the map has never been served with): RebuildMap's retrain makes the
  // training and every place's list from the stored descriptors while the map takes writes,
  // as the job does from its staged ones (MapIndex::Prepare), then switches.
  const bool peak_reset = [] {
    std::FILE* f = std::fopen("/proc/self/clear_refs", "w");
    if (f == nullptr) return false;
    const bool ok = std::fputs("5", f) >= 0;
    return std::fclose(f) == 0 && ok;
  }();
  std::atomic<bool> switching{true};
  std::atomic<int> during_ok{0}, during_failed{0};
  std::vector<double> lat_during;
  std::thread asker([&] {
    for (int q = 0; switching.load(); q = (q + 1) % queries) {
      const auto t0 = Clock::now();
      auto m = (*again)->QueryByDescriptor("m", qs[q], 1, {});
      lat_during.push_back(Ms(t0, Clock::now()));
      (m.ok() && !m->empty() ? during_ok : during_failed)++;
    }
  });
  // And a writer: a place by descriptor every 100 ms; its longest wait is how long the switch
  // held the map's writers off.
  std::vector<double> write_waits;
  int written = 0;
  std::thread writer([&] {
    for (int i = 0; switching.load(); ++i) {
      PlaceInput p;
      p.descriptor = descriptor(i, 0.1f, 7);
      p.session = "w";
      const auto t0 = Clock::now();
      auto r = (*again)->AddPlaces("m", {std::move(p)}, Clock::now() + std::chrono::minutes(30));
      write_waits.push_back(Ms(t0, Clock::now()));
      written += r.ok() && (*r)[0].status.ok();
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  });
  const auto t_switch = Clock::now();
  auto rebuilt = (*again)->RebuildMap("m", false, /*retrain=*/switch_retrains);
  const double switch_s = Ms(t_switch, Clock::now()) / 1e3;
  switching = false;
  asker.join();
  writer.join();
  const double longest_write_s =
      write_waits.empty() ? 0 : *std::max_element(write_waits.begin(), write_waits.end()) / 1e3;
  const auto [rss_switched, hwm_switch] = ResidentMiB();
  if (!rebuilt.ok()) std::fprintf(stderr, "switch: %s\n", rebuilt.status().ToString().c_str());
  double snap_s = 0, restore_s = 0;
  uint64_t snap_bytes = 0;
  const auto t_snap = Clock::now();
  auto snap = skip_snapshot ? absl::StatusOr<SnapshotInfo>(absl::CancelledError("skipped"))
                            : (*again)->CreateSnapshot("");
  snap_s = Ms(t_snap, Clock::now()) / 1e3;
  if (snap.ok()) {
    snap_bytes = snap->bytes;
    auto b = MapCore::Create(options("b"));
    const auto t0 = Clock::now();
    auto r = b.ok() ? (*b)->RestoreSnapshot(*(*again)->SnapshotPath(snap->id), {}, false)
                    : absl::StatusOr<RestoreResult>(b.status());
    restore_s = Ms(t0, Clock::now()) / 1e3;
    if (!r.ok()) std::fprintf(stderr, "restore: %s\n", r.status().ToString().c_str());
  } else if (!skip_snapshot) {
    std::fprintf(stderr, "snapshot: %s\n", snap.status().ToString().c_str());
  }
  std::printf(
      "scale: %d places of %d-d (%s), each with the model source and geometry of one of %zu "
      "scans of %s through pipeline %s (%.0f bytes a place on average)\n",
      places, dim, npy.empty() ? "random unit vectors" : npy.c_str(), payloads.size(),
      scans.empty() ? "the synthetic street" : scans.c_str(), pipeline.c_str(), payload_bytes);
  std::printf(
      "  ingest by descriptor: %.1f s, %.0f places/s over the first tenth, %.0f over the "
      "last\n",
      fill_s, first_rate, last_rate);
  std::printf(
      "  resident: %.0f MiB before the fill, %.0f MiB after it (peak %.0f MiB); index %s, "
      "%.0f MiB\n",
      rss0, rss1, hwm1, search_kind.c_str(), index_mib);
  std::printf(
      "  disk: %.2f GiB, %.1f KB per place (the store %.1f KB, data_dir/index %.1f KB: the IVF "
      "training and the exact copy's file)\n",
      disk / 1073741824.0, disk / 1000.0 / places, (disk - index_disk) / 1000.0 / places,
      index_disk / 1000.0 / places);
  std::printf(
      "  search (k 1, %d queries): p50 %.2f ms, p99 %.2f ms; top-1 = exact top-1 on %d "
      "(%.1f %%), = the place it was made from on %d\n",
      queries, Median(lat), Pct(lat, 0.99), same, 100.0 * same / queries, own);
  std::printf(
      "  restart to answering: %.1f s; then resident %.0f MiB, search p50 %.2f ms, p99 %.2f ms, "
      "top-1 = exact top-1 on %d\n",
      start_s, rss_restarted, Median(lat2), Pct(lat2, 0.99), same2);
  std::printf(
      "  a re-embedding's switch (the index built again beside the serving one%s): %.1f s%s; "
      "resident peak %.0f MiB (%s), %.2fx the restarted map's %.0f MiB; then %.0f MiB; %d "
      "queries answered meanwhile (p50 %.2f ms, p99 %.2f ms), %d failed; %d places written "
      "meanwhile, the longest write waited %.1f s\n",
      switch_retrains ? ", trained anew first from the stored descriptors"
                      : ", with the kept training",
      switch_s, rebuilt.ok() ? "" : " (failed)", hwm_switch,
      peak_reset ? "over the switch alone" : "the process's, clear_refs refused",
      rss_restarted > 0 ? hwm_switch / rss_restarted : 0.0, rss_restarted, rss_switched,
      during_ok.load(), Median(lat_during), Pct(lat_during, 0.99), during_failed.load(), written,
      longest_write_s);
  if (!skip_snapshot) {
    std::printf("  snapshot %.1f s (%.2f GiB), restore %.1f s\n", snap_s, snap_bytes / 1073741824.0,
                restore_s);
  }
  again->reset();
  std::filesystem::remove_all(root);
  return 0;
}

int Lifecycle(const std::string& config, int places, int geometry_points, int source_points,
              int repeats) {
  using namespace hitpr::server;
  const std::string root = "/tmp/hitpr-bench-lifecycle-" + std::to_string(getpid());
  auto options = [&](const std::string& dir) {
    CoreOptions o;
    o.data_dir = root + "/" + dir;
    o.model.config = config;
    o.model.device = "cpu";
    return o;
  };
  auto a = MapCore::Create(options("a"));
  if (!a.ok()) {
    std::fprintf(stderr, "%s\n", a.status().ToString().c_str());
    return 1;
  }
  (void)(*a)->CreateMap("m", MapSettings{});
  const int dim = (*a)->descriptor_dim();
  const auto t_fill = Clock::now();
  if (!FillMap(**a, places, geometry_points, source_points)) return 1;
  const double fill_s = Ms(t_fill, Clock::now()) / 1e3;
  std::vector<double> snap_s, restore_s;
  uint64_t bytes = 0;
  for (int rep = 0; rep < repeats; ++rep) {
    const auto t0 = Clock::now();
    auto info = (*a)->CreateSnapshot("");
    const auto t1 = Clock::now();
    if (!info.ok()) {
      std::fprintf(stderr, "snapshot: %s\n", info.status().ToString().c_str());
      return 1;
    }
    bytes = info->bytes;
    snap_s.push_back(Ms(t0, t1) / 1e3);
    auto b = MapCore::Create(options("b" + std::to_string(rep)));
    const auto t2 = Clock::now();
    auto r = (*b)->RestoreSnapshot(*(*a)->SnapshotPath(info->id), {}, false);
    const auto t3 = Clock::now();
    if (!r.ok() || r->places != static_cast<uint64_t>(places)) {
      std::fprintf(stderr, "restore: %s\n", r.ok() ? "wrong count" : r.status().ToString().c_str());
      return 1;
    }
    restore_s.push_back(Ms(t2, t3) / 1e3);
    b->reset();
    std::filesystem::remove_all(root + "/b" + std::to_string(rep));
    (void)(*a)->DeleteSnapshot(info->id);
    std::printf("  repeat %d: snapshot %.2f s, restore %.2f s\n", rep + 1, snap_s.back(),
                restore_s.back());
  }
  const double mib = bytes / 1048576.0;
  std::printf(
      "config %s (dim %d), %d places with %d geometry points and a %d-point model source each: "
      "fill %.1f s (%.0f places/s)\n",
      config.c_str(), dim, places, geometry_points, source_points, fill_s, places / fill_s);
  std::printf("  snapshot file %.1f MiB\n", mib);
  std::printf("  CreateSnapshot:  median %.2f s (%.0f places/s, %.0f MiB/s) over %d\n",
              Median(snap_s), places / Median(snap_s), mib / Median(snap_s), repeats);
  std::printf(
      "  RestoreSnapshot: median %.2f s (%.0f places/s, %.0f MiB/s) over %d, index rebuild "
      "included\n",
      Median(restore_s), places / Median(restore_s), mib / Median(restore_s), repeats);
  a->reset();
  std::filesystem::remove_all(root);
  return 0;
}

int Replicas(const std::string& config, const std::string& checkpoint, const std::string& store,
             int places, int geometry_points, int samples, int repeats) {
  using namespace hitpr::server;
  if (store.rfind("postgres", 0) != 0) {
    std::fprintf(stderr,
                 "replicas: --store must be a postgresql:// URL (scripts/replica-bench.sh "
                 "starts a throwaway PostgreSQL)\n");
    return 2;
  }
  const std::string root = "/tmp/hitpr-bench-replicas-" + std::to_string(getpid());
  auto options = [&](const std::string& dir) {
    CoreOptions o;
    o.data_dir = root + "/" + dir;
    o.store = store;
    if (checkpoint.empty()) {
      o.model.config = config;
    } else {
      o.model.checkpoint =
          checkpoint == "default" ? hitpr::model::DefaultCheckpointPath() : checkpoint;
    }
    o.model.device = "cpu";
    return o;
  };
  auto fail = [](const char* what, const absl::Status& s) {
    std::fprintf(stderr, "%s: %s\n", what, s.ToString().c_str());
    return 1;
  };
  auto a = MapCore::Create(options("a"));
  if (!a.ok()) return fail("replica a", a.status());
  if (auto m = (*a)->CreateMap("m", MapSettings{}); !m.ok()) return fail("create map", m.status());
  const auto t_fill = Clock::now();
  uint64_t seq = 0;
  if (!FillMap(**a, places, geometry_points, 0, &seq)) return 1;
  const double fill_s = Ms(t_fill, Clock::now()) / 1e3;
  std::printf(
      "model %s (%d-d), %d places with %d geometry points each, ingested through replica a in "
      "%.1f s (%.0f places/s)\n",
      checkpoint.empty() ? config.c_str() : checkpoint.c_str(), (*a)->descriptor_dim(), places,
      geometry_points, fill_s, places / fill_s);
  // A replica joining: from its start to SERVING (index rebuilt from the store, with the IVF
  // training and lists the store keeps, then the change feed caught up), each time with an
  // empty data_dir of its own, so that nothing of an earlier start is at hand.
  std::vector<double> catchup_s;
  std::unique_ptr<MapCore> b;
  for (int rep = 0; rep < repeats; ++rep) {
    b.reset();
    std::filesystem::remove_all(root + "/b" + std::to_string(rep));
    const auto t0 = Clock::now();
    auto late = MapCore::Create(options("b" + std::to_string(rep + 1)));
    if (!late.ok()) return fail("replica b", late.status());
    while (!(*late)->Ready()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
    catchup_s.push_back(Ms(t0, Clock::now()) / 1e3);
    b = std::move(*late);
    const double rss = ResidentMiB().first;
    std::printf("  repeat %d: joining replica ready in %.2f s (process resident %.0f MiB)\n",
                rep + 1, catchup_s.back(), rss);
  }
  std::printf("  joining replica, %d places: ready in median %.2f s over %d\n", places,
              Median(catchup_s), repeats);
  // Staleness: an ack on a, then the first moment b has applied its sequence; idle, and with a
  // writer adding 64-place groups to a meanwhile.
  const int dim = (*a)->descriptor_dim();
  for (bool loaded : {false, true}) {
    std::atomic<bool> stop{false};
    std::thread writer;
    if (loaded) {
      writer = std::thread([&] {
        for (int g = 0; !stop; ++g) {
          auto vecs = RandomUnit(64, dim, 900000 + g);
          std::vector<PlaceInput> batch(64);
          for (int i = 0; i < 64; ++i) {
            batch[i].descriptor.assign(vecs.begin() + i * dim, vecs.begin() + (i + 1) * dim);
          }
          (void)(*a)->AddPlaces("m", std::move(batch), Clock::now() + std::chrono::minutes(1));
        }
      });
    }
    std::vector<double> lag_ms;
    for (int i = 0; i < samples; ++i) {
      auto vecs = RandomUnit(1, dim, 500000 + i);
      std::vector<PlaceInput> one(1);
      one[0].descriptor = vecs;
      uint64_t s1 = 0;
      auto r = (*a)->AddPlaces("m", std::move(one), Clock::now() + std::chrono::minutes(1), &s1);
      const auto acked = Clock::now();
      if (!r.ok()) return fail("add", r.status());
      if (auto w = b->WaitForSequence(s1, Clock::now() + std::chrono::seconds(30)); !w.ok()) {
        return fail("wait", w);
      }
      lag_ms.push_back(Ms(acked, Clock::now()));
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    stop = true;
    if (writer.joinable()) writer.join();
    std::printf(
        "  ack on a -> visible on b (%s, %d samples): p50 %.2f ms, p99 %.2f ms, max %.2f "
        "ms\n",
        loaded ? "a writer adding 64-place groups to a meanwhile" : "idle", samples, Median(lag_ms),
        Pct(lag_ms, 0.99), Pct(lag_ms, 1.0));
  }
  b.reset();
  a->reset();
  std::filesystem::remove_all(root);
  return 0;
}

int Reembed(const std::string& config, int places, int repeats) {
  using namespace hitpr::server;
  const std::string root = "/tmp/hitpr-bench-reembed-" + std::to_string(getpid());
  hitpr::model::DescriptorExtractorOptions m1, m2;
  m1.config = m2.config = config;
  m1.device = m2.device = "cpu";
  m2.seed = 2;
  CoreOptions o;
  o.data_dir = root;
  o.model = m1;
  o.extra_models = {m2};
  auto core = MapCore::Create(o);
  if (!core.ok()) {
    std::fprintf(stderr, "%s\n", core.status().ToString().c_str());
    return 1;
  }
  (void)(*core)->CreateMap("m", MapSettings{});
  const int n = (*core)->model_points();
  std::vector<hitpr::PointCloud> clouds;
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  for (int done = 0; done < places;) {
    const int g = std::min(256, places - done);
    std::vector<PlaceInput> batch(g);
    for (int i = 0; i < g; ++i) {
      hitpr::PointCloud c;
      for (int k = 0; k < n; ++k) c.Add(u(rng), u(rng), 0.2f * u(rng));
      if (clouds.size() < 256) clouds.push_back(c);
      batch[i].cloud = CloudInput{std::move(c), false};
    }
    auto r = (*core)->AddPlaces("m", std::move(batch), Clock::now() + std::chrono::minutes(30));
    if (!r.ok()) {
      std::fprintf(stderr, "fill: %s\n", r.status().ToString().c_str());
      return 1;
    }
    done += g;
  }
  auto extractor = hitpr::model::DescriptorExtractor::Create(m2);
  if (!extractor.ok()) return 1;
  const int batch = (*extractor)->max_batch();
  std::vector<std::string> versions = {(*core)->model_version()};
  versions.push_back((*extractor)->model_version());
  std::vector<double> model_rate, job_rate;
  // Warm-up: the first forward passes of a model allocate its buffers.
  if (!(*extractor)->Extract(absl::MakeConstSpan(clouds).subspan(0, batch)).ok()) return 1;
  for (int rep = 0; rep < repeats; ++rep) {
    // The model alone: full batches of the same clouds.
    const auto t0 = Clock::now();
    for (std::size_t i = 0; i + batch <= clouds.size(); i += batch) {
      auto d = (*extractor)->Extract(absl::MakeConstSpan(clouds).subspan(i, batch));
      if (!d.ok()) return 1;
    }
    model_rate.push_back((clouds.size() / batch * batch) / (Ms(t0, Clock::now()) / 1e3));
    const auto t1 = Clock::now();
    auto job = (*core)->ReembedMap("m", versions[(rep + 1) % 2]);
    if (!job.ok()) {
      std::fprintf(stderr, "reembed: %s\n", job.status().ToString().c_str());
      return 1;
    }
    for (;;) {
      auto j = (*core)->GetJob(job->record.id);
      if (!j.ok() || j->record.state == hitpr::server::JobState::kFailed) {
        std::fprintf(stderr, "job: %s\n", j.ok() ? j->record.error.c_str() : "lost");
        return 1;
      }
      if (j->record.state == hitpr::server::JobState::kDone) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    job_rate.push_back(places / (Ms(t1, Clock::now()) / 1e3));
    std::printf("  repeat %d: model %.1f clouds/s, re-embed %.1f places/s (%.2f)\n", rep + 1,
                model_rate.back(), job_rate.back(), job_rate.back() / model_rate.back());
    std::fflush(stdout);
  }
  std::printf(
      "config %s, %d places, batches of %d: model median %.1f clouds/s, re-embed median %.1f "
      "places/s, ratio of medians %.2f over %d\n",
      config.c_str(), places, batch, Median(model_rate), Median(job_rate),
      Median(job_rate) / Median(model_rate), repeats);
  core->reset();
  std::filesystem::remove_all(root);
  return 0;
}

int main(int argc, char** argv) {
  hitpr::EnsurePassiveOpenMpWait(argv);
  CLI::App app{"hitpr-server-bench: server latency and index search benchmarks"};
  app.require_subcommand(1);
  std::string config = "lite";
  int places = 1000, queries = 50, dim = 1024, threads = 0;
  std::vector<int> sizes = {10000, 100000};
  auto* lat = app.add_subcommand("latency", "gRPC QueryPlace vs in-process descriptor + search");
  lat->add_option("--config", config, "model configuration (random weights)")
      ->capture_default_str();
  lat->add_option("--places", places)->capture_default_str();
  lat->add_option("--queries", queries)->capture_default_str();
  auto* search = app.add_subcommand("search", "index search latency per type and size");
  search->add_option("--dim", dim)->capture_default_str();
  search->add_option("--sizes", sizes)->delimiter(',');
  search->add_option("--queries", queries)->capture_default_str();
  std::string descriptors;
  int fill_to = 100000, exclude_recent = 50;
  search->add_option("--descriptors", descriptors,
                     "real descriptors (.npy [N, D] float32, frame order)");
  search->add_option("--fill-to", fill_to, "with --descriptors: places in the map")
      ->capture_default_str();
  search->add_option("--exclude-recent", exclude_recent, "with --descriptors: frames a query skips")
      ->capture_default_str();
  std::vector<std::string> variants = {"auto", "ivf16", "ivf32"};
  search
      ->add_option("--variants", variants,
                   "with --descriptors: indexes compared with flat (auto, ivf16, ivf32)")
      ->delimiter(',')
      ->check(CLI::IsMember({"auto", "ivf16", "ivf32"}))
      ->capture_default_str();
  int geometry_points = 4000, source_points = 4096, repeats = 3;
  auto* life = app.add_subcommand("lifecycle", "online snapshot and restore of a large map");
  life->add_option("--config", config, "model configuration (its descriptor size)")
      ->capture_default_str();
  life->add_option("--places", places)->default_val(100000);
  life->add_option("--geometry-points", geometry_points, "stored geometry per place")
      ->capture_default_str();
  life->add_option("--source-points", source_points,
                   "model source per place (0: none, as for places added by descriptor)")
      ->capture_default_str();
  life->add_option("--repeats", repeats)->capture_default_str();
  auto* reembed = app.add_subcommand("reembed", "ReembedMap's rate against the model's throughput");
  reembed->add_option("--config", config, "model configuration (random weights)")
      ->capture_default_str();
  reembed->add_option("--places", places)->default_val(1000);
  reembed->add_option("--repeats", repeats)->capture_default_str();
  std::string store;
  int samples = 500;
  auto* replicas = app.add_subcommand(
      "replicas", "two replicas over one PostgreSQL: late catch-up and ack-to-visible staleness");
  replicas->add_option("--store", store, "postgresql:// URL of an empty database")->required();
  replicas->add_option("--config", config, "model configuration (its descriptor size)")
      ->capture_default_str();
  std::string replica_checkpoint;
  replicas->add_option(
      "--checkpoint", replica_checkpoint,
      "a checkpoint instead (default: the shipped model), for its descriptor size");
  replicas->add_option("--places", places)->default_val(100000);
  replicas->add_option("--geometry-points", geometry_points, "stored geometry per place")
      ->capture_default_str();
  replicas->add_option("--samples", samples, "staleness samples per run")->capture_default_str();
  replicas->add_option("--repeats", repeats, "late-replica starts")->capture_default_str();
  std::string checkpoint = "default";
  auto* scale = app.add_subcommand(
      "scale", "one map at a size: ingest rate, memory, disk, search, restart, snapshot");
  scale->add_option("--places", places)->default_val(100000);
  scale->add_option("--checkpoint", checkpoint, "the model (its descriptor size)")
      ->capture_default_str();
  scale->add_option("--descriptors", descriptors, "real descriptors (.npy [N, D] float32)");
  scale->add_option("--queries", queries)->default_val(200);
  std::string scans, pipeline = "bev-disc";
  scale->add_option("--scans", scans,
                    "raw scans (a folder of KITTI .bin / .pcd) whose packed model source and "
                    "geometry the places keep (default: synthetic street scans)");
  scale->add_option("--pipeline", pipeline, "the map's pipeline (what the CLI picks for HDL-64)")
      ->capture_default_str();
  bool skip_snapshot = false;
  int pca_dim = 0;
  scale->add_option("--pca-dim", pca_dim, "the map's pca_dim (IVF codes after PCA; 0: off)")
      ->capture_default_str();
  scale->add_flag("--skip-snapshot", skip_snapshot,
                  "no snapshot and restore (they need twice the store's disk again)");
  bool switch_retrains = false;
  scale->add_flag("--switch-retrains", switch_retrains,
                  "the re-embedding's switch is trained anew first (as one to another model "
                  "is), from the stored descriptors, instead of using the kept training");
  int nlist = 4000, nprobe = 16;
  auto* scan = app.add_subcommand("ivf-scan", "FAISS's IVF search against the project's scan");
  scan->add_option("--descriptors", descriptors, "real descriptors (.npy [N, D] float32)");
  scan->add_option("--places", places)->default_val(1000000);
  scan->add_option("--dim", dim, "without --descriptors")->default_val(1624);
  scan->add_option("--nlist", nlist, "lists (what auto gives 1 M places)")->capture_default_str();
  scan->add_option("--nprobe", nprobe, "lists probed (auto's at 1,624-d)")->capture_default_str();
  scan->add_option("--queries", queries)->default_val(200);
  app.add_option("--threads", threads, "compute threads (0 = all)");
  CLI11_PARSE(app, argc, argv);
  hitpr::model::SetComputeThreads(threads);
  if (*scan) return IvfScanBench(descriptors, places, dim, nlist, nprobe, queries);
  if (*lat) return Latency(config, places, queries);
  if (*life) return Lifecycle(config, places, geometry_points, source_points, repeats);
  if (*reembed) return Reembed(config, places, repeats);
  if (*scale) {
    return Scale(checkpoint, places, descriptors, queries, scans, pipeline, skip_snapshot, pca_dim,
                 switch_retrains);
  }
  if (*replicas)
    return Replicas(config, replica_checkpoint, store, places, geometry_points, samples, repeats);
  if (!descriptors.empty())
    return SearchReal(descriptors, fill_to, queries, exclude_recent, variants);
  return Search(dim, sizes, queries);
}
