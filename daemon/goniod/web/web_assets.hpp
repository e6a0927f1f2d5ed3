// The web page's files, compiled into goniod (web/embed.cmake writes their bytes at build time):
// the page's own (daemon/goniod/web/) and Debian's libjs-dygraphs. Served by api.cpp at their
// paths with their content type and ETag.
#pragma once

#include <string_view>
#include <vector>

namespace gonio::goniod::web {

struct Asset {
  std::string_view path;          // "/", "/web/app.js", ...
  std::string_view content_type;  // with charset for text
  std::string_view etag;          // quoted: "\"0123abcd...\"" (the start of the file's SHA-256)
  std::string_view body;
};

const std::vector<Asset>& assets();

}  // namespace gonio::goniod::web
