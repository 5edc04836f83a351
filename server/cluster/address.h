// The addresses cluster mode takes: etcd's endpoints and a node's
// --advertise.

#ifndef CCBETA_SERVER_CLUSTER_ADDRESS_H_
#define CCBETA_SERVER_CLUSTER_ADDRESS_H_

#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace ccbeta::cluster {

// OK for unix:PATH (a path of at least one byte) and host:port (a host of
// printable ASCII, a port 1 to 65535); else InvalidArgument naming `what`.
absl::Status CheckAddress(absl::string_view what, const std::string& address);

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_ADDRESS_H_
