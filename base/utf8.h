// Whether bytes are well-formed UTF-8, for the strings that go into a proto3
// `string` field (protobuf refuses to parse anything else, and logs about
// it when serializing): names, descriptions, paths sent to ccbetad.

#ifndef CCBETA_BASE_UTF8_H_
#define CCBETA_BASE_UTF8_H_

#include <cstdint>

#include "absl/strings/string_view.h"

namespace ccbeta {

// Whether `s` is well-formed UTF-8 (no overlong forms, no surrogates).
inline bool IsUtf8(absl::string_view s) {
  size_t i = 0;
  while (i < s.size()) {
    const unsigned char c = s[i];
    if (c < 0x80) {
      ++i;
      continue;
    }
    int n;
    uint32_t cp;
    if ((c & 0xe0) == 0xc0) {
      n = 1, cp = c & 0x1f;
    } else if ((c & 0xf0) == 0xe0) {
      n = 2, cp = c & 0x0f;
    } else if ((c & 0xf8) == 0xf0) {
      n = 3, cp = c & 0x07;
    } else {
      return false;
    }
    if (i + n >= s.size()) return false;
    for (int k = 1; k <= n; ++k) {
      const unsigned char next = s[i + k];
      if ((next & 0xc0) != 0x80) return false;
      cp = cp << 6 | (next & 0x3f);
    }
    const uint32_t least[] = {0, 0x80, 0x800, 0x10000};
    if (cp < least[n] || cp > 0x10ffff || (cp >= 0xd800 && cp <= 0xdfff)) return false;
    i += n + 1;
  }
  return true;
}

}  // namespace ccbeta

#endif  // CCBETA_BASE_UTF8_H_
