// A double as the shortest text that reads back to the same double (1e+100,
// 1.0000000001e+100, 0.1): for messages that quote a number a user typed.

#ifndef CCBETA_BASE_NUMBERS_H_
#define CCBETA_BASE_NUMBERS_H_

#include <charconv>
#include <string>

namespace ccbeta {

inline std::string ShortestDouble(double v) {
  char buffer[32];  // the longest, -2.2250738585072014e-308, is 24
  const std::to_chars_result r = std::to_chars(buffer, buffer + sizeof buffer, v);
  return std::string(buffer, r.ptr);
}

}  // namespace ccbeta

#endif  // CCBETA_BASE_NUMBERS_H_
