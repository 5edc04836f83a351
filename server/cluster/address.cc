#include "server/cluster/address.h"

#include <cstdint>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"

namespace ccbeta::cluster {

absl::Status CheckAddress(absl::string_view what, const std::string& address) {
  if (absl::StartsWith(address, "unix:")) {
    if (address.size() > 5) return absl::OkStatus();
    return absl::InvalidArgumentError(absl::StrCat(what, " \"unix:\" names no socket"));
  }
  const size_t colon = address.rfind(':');
  uint32_t port = 0;
  bool ok = colon != std::string::npos && colon != 0 &&
            absl::SimpleAtoi(absl::string_view(address).substr(colon + 1), &port) && port != 0 &&
            port <= 65535;
  for (size_t i = 0; ok && i < colon; ++i) ok = absl::ascii_isgraph(address[i]);
  if (!ok) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " \"", absl::CHexEscape(address), "\" is not host:port or unix:PATH"));
  }
  return absl::OkStatus();
}

}  // namespace ccbeta::cluster
