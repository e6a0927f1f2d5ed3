// Readers of the measured-BSDF files goniod's exports write (docs/file-formats.md), for the tests
// only: they read every file back and compare it with the samples it came from. The writers and
// the types they share (ExportSample, ExportMetadata, ZemaxTable) are the product's, in
// gonio/daemon/export.hpp. Pure: text in, values out.
#pragma once

#include <map>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "gonio/daemon/export.hpp"

namespace gonio::test {

// Thrown by the readers: names the line and what is wrong there.
struct ParseError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// A CSV export: its "# key: value" metadata and one sample a row.
struct CsvFile {
  daemon::ExportMetadata metadata;
  std::vector<daemon::ExportSample> samples;
};
CsvFile parse_csv(std::string_view text);

// A Zemax tabular BSDF file; "# key: value" comment lines land in comments.
daemon::ZemaxTable parse_zemax(std::string_view text);

// One pab-opto Mountain text file (one incidence and side).
struct PaboptoFile {
  double intheta = 0, inphi = 0;
  std::map<std::string, std::string> params;  // every "#param key value" and "#key value" line
  struct Point {
    double theta = 0, phi = 0, value = 0;
  };
  std::vector<Point> points;
};
PaboptoFile parse_pabopto(std::string_view text);

}  // namespace gonio::test
