#pragma once

// Counts the final code of every RPC the server answers, as the client sees it, into
// hitpr_requests_total{method,code} and hitpr_request_duration_seconds{method}: also calls
// that never reach a handler's body (unparseable requests, unknown methods), which the
// handlers themselves cannot count. Method labels are the service's method names; any other
// path is "unknown" (clients cannot grow the label set).

#include <grpcpp/support/server_interceptor.h>

namespace hitpr::server {

class RequestMetricsInterceptorFactory
    : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  grpc::experimental::Interceptor* CreateServerInterceptor(
      grpc::experimental::ServerRpcInfo* info) override;
};

// "/hitpr.v1.MapServer/QueryPlace" -> "QueryPlace"; health and reflection keep their method
// names; anything else -> "unknown".
std::string MethodLabel(const char* full_method);

}  // namespace hitpr::server
