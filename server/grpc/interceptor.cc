#include "server/grpc/interceptor.h"

#include <chrono>
#include <set>
#include <string>

#include "absl/status/status.h"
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
  static const std::set<std::string> known = {
      "/hitpr.v1.MapServer/CreateMap",
      "/hitpr.v1.MapServer/ListMaps",
      "/hitpr.v1.MapServer/DeleteMap",
      "/hitpr.v1.MapServer/RebuildMap",
      "/hitpr.v1.MapServer/AddPlace",
      "/hitpr.v1.MapServer/IngestPlaces",
      "/hitpr.v1.MapServer/QueryPlace",
      "/hitpr.v1.MapServer/QueryByDescriptor",
      "/hitpr.v1.MapServer/ComputeDescriptor",
      "/hitpr.v1.MapServer/GetPlace",
      "/hitpr.v1.MapServer/DeletePlaces",
      "/hitpr.v1.MapServer/GetStats",
      "/grpc.health.v1.Health/Check",
      "/grpc.health.v1.Health/Watch",
      "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"};
  const std::string m = full_method ? full_method : "";
  if (!known.count(m)) return "unknown";
  return m.substr(m.rfind('/') + 1);
}

grpc::experimental::Interceptor* RequestMetricsInterceptorFactory::CreateServerInterceptor(
    grpc::experimental::ServerRpcInfo* info) {
  return new RequestMetricsInterceptor(info->method());
}

}  // namespace hitpr::server
