#include <cstdio>

#include "client/map_client.h"
#include "client/wire.h"

int main() {
  hitpr::client::MapClientOptions o;
  o.target = "127.0.0.1:1";
  o.deadline_ms = 200;
  auto client = hitpr::client::MapClient::Create(o);
  if (!client.ok()) return 1;
  hitpr::PointCloud c;
  c.Add(1, 2, 3);
  auto wire = hitpr::client::ToWire(c, true);
  // Nothing listens on port 1: the call must fail cleanly.
  const bool failed = !(*client)->Health().ok();
  std::printf("consumer linked; %u point(s) encoded; health against nothing %s\n",
              wire.num_points(), failed ? "fails as expected" : "unexpectedly succeeded");
  return failed ? 0 : 1;
}
