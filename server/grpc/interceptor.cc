#include "server/grpc/interceptor.h"

#include <chrono>
#include <set>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "google/protobuf/descriptor.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/metrics.h"

namespace hitpr::server {

namespace {

using Clock = std::chrono::steady_clock;
using grpc::experimental::InterceptionHookPoints;

class RequestMetricsInterceptor : public grpc::experimental::Interceptor {
 public:
  explicit RequestMetricsInterceptor(const char* method) : method_(MethodLabel(method)) {}

  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(InterceptionHookPoints::PRE_SEND_STATUS)) {
      const grpc::Status s = methods->GetSendStatus();
      const double seconds = std::chrono::duration<double>(Clock::now() - t0_).count();
      Metrics::Global().ObserveRequest(
          method_,
          absl::StatusCodeToString(static_cast<absl::StatusCode>(static_cast<int>(s.error_code()))),
          seconds);
    }
    methods->Proceed();
  }

 private:
  std::string method_;
  Clock::time_point t0_ = Clock::now();
};

}  // namespace

std::string MethodLabel(const char* full_method) {
  // Every method of the services this server registers, from their generated descriptors, so
  // that a new RPC is labelled by its name without a list to keep in step.
  static const std::set<std::string> known = [] {
    std::set<std::string> names;
    const auto* pool = google::protobuf::DescriptorPool::generated_pool();
    for (const char* service : {"hitpr.v1.MapServer", "grpc.health.v1.Health"}) {
      const google::protobuf::ServiceDescriptor* d = pool->FindServiceByName(service);
      if (d == nullptr) continue;
      for (int i = 0; i < d->method_count(); ++i) {
        names.insert(absl::StrCat("/", service, "/", d->method(i)->name()));
      }
    }
    // Reflection comes with gRPC's plugin, whose descriptor is not in the generated pool.
    names.insert("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo");
    return names;
  }();
  const std::string m = full_method ? full_method : "";
  if (!known.count(m)) return "unknown";
  return m.substr(m.rfind('/') + 1);
}

grpc::experimental::Interceptor* RequestMetricsInterceptorFactory::CreateServerInterceptor(
    grpc::experimental::ServerRpcInfo* info) {
  return new RequestMetricsInterceptor(info->method());
}

}  // namespace hitpr::server
