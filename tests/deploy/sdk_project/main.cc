// A user's program on the installed C++ client: creates a table on the
// ccbetad at argv[1], streams returns to one entry exactly once, and prints
// the server's version and the entry's estimate.
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "client/client.h"

int main(int argc, char** argv) {
  if (argc != 2) return 2;
  std::unique_ptr<ccbeta::Client> client = ccbeta::Client::Connect(argv[1]);
  ccbeta::v1::Table spec;
  spec.set_name("sdk.q");
  spec.add_shape(16);
  spec.add_shape(4);
  if (auto t = client->CreateTable(spec); !t.ok()) {
    std::fprintf(stderr, "create: %s\n", t.status().ToString().c_str());
    return 1;
  }
  ccbeta::LockstepStream::Options options;
  options.producer_id = "sdk-user";
  auto stream = ccbeta::LockstepStream::Open(client.get(), options);
  if (!stream.ok()) return 1;
  const std::vector<uint64_t> keys = {5, 5, 5};
  const std::vector<double> values = {1.0, 1.0, 1.0};
  auto r = (*stream)->Apply("sdk.q", keys, values);
  if (!r.ok() || !(*stream)->Sync().ok()) {
    std::fprintf(stderr, "apply: %s\n", r.status().ToString().c_str());
    return 1;
  }
  auto info = client->GetServerInfo();
  auto entries = client->Lookup("sdk.q", {5});
  if (!info.ok() || !entries.ok()) return 1;
  std::printf("server %s; entry 5: estimate %.6f after %llu updates\n", info->version().c_str(),
              (*entries)[0].estimate(),
              static_cast<unsigned long long>((*entries)[0].count()));
  return 0;
}
