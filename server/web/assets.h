// The web view's page, script and style sheet (server/web/assets/), compiled
// into the binary by embed.cmake: nothing is fetched from anywhere at run
// time, and there is no build step for them.

#ifndef CCBETA_SERVER_WEB_ASSETS_H_
#define CCBETA_SERVER_WEB_ASSETS_H_

#include <cstddef>
#include <cstring>
#include <string_view>

namespace ccbeta::web {

struct Asset {
  const char* path;  // "/index.html", "/view.js", ...
  const char* content_type;
  const unsigned char* data;
  size_t size;
};

extern const Asset kAssets[];
extern const size_t kAssetCount;

// The asset served at `path` ("/" is "/index.html"), or nullptr.
inline const Asset* FindAsset(std::string_view path) {
  if (path == "/") path = "/index.html";
  for (size_t i = 0; i < kAssetCount; ++i) {
    if (path == kAssets[i].path) return &kAssets[i];
  }
  return nullptr;
}

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_ASSETS_H_
