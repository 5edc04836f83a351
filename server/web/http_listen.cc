#include "server/web/http_listen.h"

#include <arpa/inet.h>

#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace ccbeta::web {
namespace {

bool IsIpv4(const std::string& host) {
  in_addr a;
  return inet_pton(AF_INET, host.c_str(), &a) == 1;
}

bool IsIpv6(const std::string& host) {  // without brackets
  in6_addr a;
  return inet_pton(AF_INET6, host.c_str(), &a) == 1;
}

// The host part of a Host header or of an origin's authority: "[::1]:80"
// gives "[::1]", "Example.com:80" gives "example.com"; empty when malformed.
std::string HostPart(absl::string_view authority) {
  if (absl::StartsWith(authority, "[")) {
    const size_t close = authority.find(']');
    if (close == absl::string_view::npos) return "";
    absl::string_view rest = authority.substr(close + 1);
    if (!rest.empty() && !absl::StartsWith(rest, ":")) return "";
    return std::string(authority.substr(0, close + 1));
  }
  const size_t colon = authority.rfind(':');
  return absl::AsciiStrToLower(colon == absl::string_view::npos ? authority
                                                                : authority.substr(0, colon));
}

bool NameAllowed(const std::string& host, absl::Span<const std::string> allowed) {
  if (host.empty()) return false;
  if (host == "localhost" || IsIpv4(host)) return true;
  if (host.size() > 2 && host.front() == '[' && host.back() == ']' &&
      IsIpv6(host.substr(1, host.size() - 2))) {
    return true;
  }
  return std::any_of(allowed.begin(), allowed.end(), [&](const std::string& a) {
    return a == "*" || absl::EqualsIgnoreCase(a, host);
  });
}

}  // namespace

bool ListenAddress::loopback() const {
  if (host == "localhost" || (IsIpv4(host) && absl::StartsWith(host, "127."))) return true;
  in6_addr a;
  if (host.size() < 2 || host.front() != '[' || host.back() != ']' ||
      inet_pton(AF_INET6, host.substr(1, host.size() - 2).c_str(), &a) != 1) {
    return false;
  }
  // ::1, or 127.x.y.z mapped into IPv6 (::ffff:127.0.0.1).
  return IN6_IS_ADDR_LOOPBACK(&a) || (IN6_IS_ADDR_V4MAPPED(&a) && a.s6_addr[12] == 127);
}

std::string ListenAddress::ToString() const { return absl::StrCat(host, ":", port); }

absl::StatusOr<std::vector<ListenAddress>> ParseListenList(absl::string_view list) {
  std::vector<ListenAddress> out;
  for (absl::string_view item : absl::StrSplit(list, ',')) {
    item = absl::StripAsciiWhitespace(item);
    ListenAddress a;
    absl::string_view port = item;
    const size_t colon = item.rfind(':');
    if (colon == absl::string_view::npos) {
      a.host = "127.0.0.1";
    } else {
      a.host = std::string(item.substr(0, colon));
      port = item.substr(colon + 1);
      if (a.host == "localhost") a.host = "127.0.0.1";
      const bool bracketed = absl::StartsWith(a.host, "[") && absl::EndsWith(a.host, "]");
      if (bracketed ? !IsIpv6(a.host.substr(1, a.host.size() - 2)) : !IsIpv4(a.host)) {
        return absl::InvalidArgumentError(absl::StrCat(
            "\"", absl::CHexEscape(item),
            "\" is not IP:port (an IPv4 address, or IPv6 in brackets: [::1]:8080)"));
      }
    }
    if (port.empty() || port.size() > 5 || !std::all_of(port.begin(), port.end(), absl::ascii_isdigit) ||
        !absl::SimpleAtoi(port, &a.port) || a.port > 65535) {
      return absl::InvalidArgumentError(absl::StrCat(
          "\"", absl::CHexEscape(item), "\": the port must be a number in [0, 65535]"));
    }
    out.push_back(std::move(a));
  }
  return out;
}

bool HostAllowed(absl::string_view host_header, absl::Span<const std::string> allowed_hosts) {
  if (host_header.empty()) return true;  // HTTP/1.0 without Host: not a browser
  return NameAllowed(HostPart(host_header), allowed_hosts);
}

bool OriginAllowed(absl::string_view origin, absl::Span<const std::string> allowed_hosts) {
  if (origin.empty()) return true;
  if (!absl::ConsumePrefix(&origin, "http://") && !absl::ConsumePrefix(&origin, "https://")) {
    return false;  // "null", or a scheme no page of ours has
  }
  return NameAllowed(HostPart(origin), allowed_hosts);
}

}  // namespace ccbeta::web
