// hitpr-server: the map server. Runs with no arguments on embedded defaults.

#include <signal.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstdlib>
#include <iostream>

#include "common/runtime.h"
#include "model/descriptor_extractor.h"
#include "server/config.h"
#include "server/grpc/server.h"

extern char** environ;

namespace {

volatile sig_atomic_t g_signal = 0;
void OnSignal(int sig) { g_signal = sig; }

}  // namespace

int main(int argc, char** argv) {
  hitpr::EnsurePassiveOpenMpWait(argv);
  std::vector<std::pair<std::string, std::string>> env;
  for (char** e = environ; *e; ++e) {
    std::string kv(*e);
    auto eq = kv.find('=');
    if (eq != std::string::npos && kv.rfind("HITPR_", 0) == 0)
      env.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
  }
  auto config = hitpr::server::LoadServerConfig(argc, argv, env);
  if (!config.ok()) {
    std::cerr << "hitpr-server: " << config.status().message() << "\n";
    return 2;
  }
  if (config->help_shown) return 0;
  spdlog::set_level(spdlog::level::from_str(config->log_level));
  spdlog::info("hitpr-server starting; effective configuration:");
  for (const auto& [k, v] : config->effective) spdlog::info("  {} = {}", k, v);
  spdlog::info("  model: {}", config->model_note);
  if (config->server.core.model.checkpoint.empty()) spdlog::warn("{}", config->model_note);
  hitpr::model::SetComputeThreads(config->server.core.model.threads);

  struct sigaction sa {};
  sa.sa_handler = OnSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
  signal(SIGPIPE, SIG_IGN);

  auto server = hitpr::server::HitprServer::Start(config->server);
  if (!server.ok()) {
    // A refusal before anything listens (a configuration file, the data directory's lock, the
    // address): one line on stderr and status 2, like a flag error.
    std::cerr << "hitpr-server: " << server.status().message() << "\n";
    return 2;
  }
  // Wait for the load or a signal, whichever comes first.
  std::thread ready([&] {
    if (auto s = (*server)->WaitReady(); !s.ok()) {
      spdlog::error("cannot serve: {}", std::string(s.message()));
      g_signal = -1;
    }
  });
  while (g_signal == 0) usleep(50'000);
  const int sig = g_signal;
  ready.join();
  if (sig > 0) spdlog::info("signal {}: shutting down", sig);
  (*server)->Shutdown();
  return sig < 0 ? 1 : 0;
}
