#include "server/cluster/address.h"

#include <arpa/inet.h>
#include <netinet/in.h>

#include <cstdint>

#include "absl/status/statusor.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace ccbeta::cluster {
namespace {

constexpr size_t kMaxHost = 253;  // DNS's limit on a name

bool DnsName(absl::string_view host) {
  if (host.empty() || host.size() > kMaxHost) return false;
  for (absl::string_view label : absl::StrSplit(host, '.')) {
    if (label.empty() || label.size() > 63 || label.front() == '-' || label.back() == '-') {
      return false;
    }
    for (char c : label) {
      if (!absl::ascii_isalnum(c) && c != '-') return false;
    }
  }
  return true;
}

// The address's host: OK and whether it is an unspecified (wildcard)
// address, or InvalidArgument.
absl::StatusOr<bool> CheckHost(absl::string_view host) {
  if (absl::StartsWith(host, "[")) {
    in6_addr a;
    const std::string inner(host.substr(1, host.size() >= 2 ? host.size() - 2 : 0));
    if (!absl::EndsWith(host, "]") || inet_pton(AF_INET6, inner.c_str(), &a) != 1) {
      return absl::InvalidArgumentError("its host in brackets is not an IPv6 address");
    }
    const bool v4_any = IN6_IS_ADDR_V4MAPPED(&a) && a.s6_addr[12] == 0 && a.s6_addr[13] == 0 &&
                        a.s6_addr[14] == 0 && a.s6_addr[15] == 0;
    return IN6_IS_ADDR_UNSPECIFIED(&a) || v4_any;
  }
  if (absl::StrContains(host, ':')) {
    return absl::InvalidArgumentError("an IPv6 host goes in brackets: [::1]:50051");
  }
  if (host.find_first_not_of("0123456789.") == absl::string_view::npos) {
    in_addr a;
    if (inet_pton(AF_INET, std::string(host).c_str(), &a) != 1) {
      return absl::InvalidArgumentError("its host is not an IPv4 address (four numbers 0-255)");
    }
    return a.s_addr == INADDR_ANY;
  }
  if (!DnsName(host)) {
    return absl::InvalidArgumentError(
        "its host is not a host name (labels of letters, digits and '-', at most 253 bytes)");
  }
  return false;
}

}  // namespace

absl::Status CheckAddress(absl::string_view what, const std::string& address, bool allow_wildcard) {
  const std::string shown = absl::CHexEscape(address.substr(0, 200));
  if (absl::StartsWith(address, "unix:")) {
    // sockaddr_un holds 108 bytes, the NUL included; and a path with
    // control characters would reach clients' terminals and logs.
    const absl::string_view path = absl::string_view(address).substr(5);
    if (path.empty() || path[0] != '/') {
      return absl::InvalidArgumentError(
          absl::StrCat(what, " \"", shown, "\": a unix socket's path must be absolute"));
    }
    if (path.size() > 107) {
      return absl::InvalidArgumentError(absl::StrCat(
          what, " \"", shown, "\": a unix socket's path is at most 107 bytes, not ", path.size()));
    }
    for (const char c : path) {
      if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
        return absl::InvalidArgumentError(
            absl::StrCat(what, " \"", shown, "\": a control character in the path"));
      }
    }
    return absl::OkStatus();
  }
  if (absl::StrContains(address, "://")) {
    return absl::InvalidArgumentError(absl::StrCat(
        what, " \"", shown, "\": no scheme, host:port or unix:PATH (TLS is its own flag)"));
  }
  const size_t colon = address.rfind(':');
  const absl::string_view digits = colon == std::string::npos
                                       ? absl::string_view()
                                       : absl::string_view(address).substr(colon + 1);
  uint32_t port = 0;
  // (All digits: SimpleAtoi takes "80\r", a flags file's CRLF, and " 80".)
  if (colon == std::string::npos || colon == 0 || digits.empty() ||
      digits.find_first_not_of("0123456789") != absl::string_view::npos ||
      !absl::SimpleAtoi(digits, &port) || port == 0 || port > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " \"", shown, "\" is not host:port or unix:PATH"));
  }
  absl::StatusOr<bool> wildcard = CheckHost(absl::string_view(address).substr(0, colon));
  if (!wildcard.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " \"", shown, "\": ", wildcard.status().message()));
  }
  if (*wildcard && !allow_wildcard) {
    return absl::InvalidArgumentError(absl::StrCat(
        what, " \"", shown, "\" is a wildcard address: clients need one they can reach"));
  }
  return absl::OkStatus();
}

}  // namespace ccbeta::cluster
