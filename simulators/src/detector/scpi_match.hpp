// SCPI program headers as instruments read them (IEEE 488.2 / SCPI-99 section 6): nodes separated
// by ':', a leading ':' optional, each node in its short form (the capitals of the manual's
// spelling) or its long form, case-insensitive, nodes in [brackets] optional. The twins match what
// a driver sends against the manual's spelling, so they accept what the real meter accepts
// ("SENS:CURR:RANG", ":sense:current:dc:range:upper") and not only the driver's own strings.
#pragma once

#include <cctype>
#include <string>
#include <string_view>
#include <vector>

namespace gonio::sim::detail {

struct ScpiNode {
  std::string long_form;   // upper-cased
  std::string short_form;  // the capitals of the spelling
  bool optional = false;
};

inline std::vector<ScpiNode> scpi_pattern(std::string_view spelling) {
  std::vector<ScpiNode> nodes;
  bool optional = false;
  std::string word;
  const auto flush = [&] {
    if (word.empty()) return;
    ScpiNode node;
    for (const char c : word) {
      node.long_form += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      if (std::isupper(static_cast<unsigned char>(c)) || c == '*' || c == '?') node.short_form += c;
    }
    node.optional = optional;
    nodes.push_back(node);
    word.clear();
  };
  for (const char c : spelling) {
    if (c == '[') {
      flush();
      optional = true;
    } else if (c == ']') {
      flush();
      optional = false;
    } else if (c == ':') {
      flush();
    } else {
      word += c;
    }
  }
  flush();
  return nodes;
}

inline std::vector<std::string> scpi_header_nodes(std::string_view header) {
  std::vector<std::string> nodes;
  if (!header.empty() && header.front() == ':') header.remove_prefix(1);
  std::string node;
  for (const char c : header) {
    if (c == ':') {
      nodes.push_back(node);
      node.clear();
    } else {
      node += static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
    }
  }
  nodes.push_back(node);
  return nodes;
}

inline bool scpi_nodes_match(const std::vector<std::string>& header, std::size_t h, const std::vector<ScpiNode>& pattern,
                             std::size_t p) {
  if (p == pattern.size()) return h == header.size();
  const ScpiNode& node = pattern[p];
  if (h < header.size() && (header[h] == node.long_form || header[h] == node.short_form) &&
      scpi_nodes_match(header, h + 1, pattern, p + 1))
    return true;
  return node.optional && scpi_nodes_match(header, h, pattern, p + 1);
}

// True when `header` (without '?' and without its argument) is a spelling of `manual`, e.g.
// scpi_is("SENS:CURR:RANG", "[SENSe:]CURRent[:DC]:RANGe[:UPPer]").
inline bool scpi_is(std::string_view header, std::string_view manual) {
  return scpi_nodes_match(scpi_header_nodes(header), 0, scpi_pattern(manual), 0);
}

}  // namespace gonio::sim::detail
