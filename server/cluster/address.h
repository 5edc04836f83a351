// The addresses cluster mode takes: etcd's endpoints and a node's
// --advertise.

#ifndef CCBETA_SERVER_CLUSTER_ADDRESS_H_
#define CCBETA_SERVER_CLUSTER_ADDRESS_H_

#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace ccbeta::cluster {

// OK for unix:PATH (an absolute path) and host:port, where the host is an
// IPv4 address, an IPv6 one in brackets, or a DNS name, and the port 1 to
// 65535; unless `allow_wildcard`, not an unspecified address (0.0.0.0, [::],
// [::ffff:0.0.0.0]). Else InvalidArgument naming `what` and quoting the
// address escaped (and cut at 200 bytes).
absl::Status CheckAddress(absl::string_view what, const std::string& address,
                          bool allow_wildcard = true);

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_ADDRESS_H_
