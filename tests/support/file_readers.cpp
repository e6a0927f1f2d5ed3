#include "file_readers.hpp"

#include <charconv>
#include <cmath>
#include <cstdint>
#include <system_error>
#include <utility>

namespace gonio::test {
namespace {

using daemon::ExportMetadata;
using daemon::ExportSample;
using daemon::ZemaxTable;

// The CSV writer's column line, spelled out here so that a change to it shows as a refusal.
constexpr const char* kCsvColumns = "theta_i,theta_o,phi_o,side,bsdf,sigma,cos_corrected,flags,masked";

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t' || s.front() == '\r')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

std::vector<std::string_view> lines_of(std::string_view text) {
  std::vector<std::string_view> lines;
  while (!text.empty()) {
    const std::size_t end = text.find('\n');
    lines.push_back(text.substr(0, end));
    if (end == std::string_view::npos) break;
    text.remove_prefix(end + 1);
  }
  return lines;
}

std::vector<std::string_view> split(std::string_view s, std::string_view separators) {
  std::vector<std::string_view> parts;
  std::size_t start = 0;
  while (start <= s.size()) {
    const std::size_t end = s.find_first_of(separators, start);
    parts.push_back(s.substr(start, end == std::string_view::npos ? std::string_view::npos : end - start));
    if (end == std::string_view::npos) break;
    start = end + 1;
  }
  return parts;
}

std::vector<std::string_view> words(std::string_view s) {
  std::vector<std::string_view> out;
  for (std::string_view w : split(s, " \t\r"))
    if (!w.empty()) out.push_back(w);
  return out;
}

[[noreturn]] void fail(std::size_t line, const std::string& what) {
  throw ParseError("line " + std::to_string(line) + ": " + what);
}

double to_double(std::string_view s, std::size_t line, const char* field) {
  s = trim(s);
  double x = 0;
  const auto result = std::from_chars(s.data(), s.data() + s.size(), x);
  if (result.ec != std::errc() || result.ptr != s.data() + s.size() || !std::isfinite(x))
    fail(line, std::string(field) + " is not a finite number: '" + std::string(s) + "'");
  return x;
}

std::size_t to_count(std::string_view s, std::size_t line, const char* field) {
  s = trim(s);
  std::size_t n = 0;
  const auto result = std::from_chars(s.data(), s.data() + s.size(), n);
  if (result.ec != std::errc() || result.ptr != s.data() + s.size())
    fail(line, std::string(field) + " is not a count: '" + std::string(s) + "'");
  // A table of more than a million angles per axis is not a measurement; refuse before allocating.
  if (n > 1000000) fail(line, std::string(field) + " count " + std::string(s) + " is too large");
  return n;
}

// Reads one "# key: value" line into `m` (unknown keys are prose and ignored).
void read_metadata(std::string_view comment, std::size_t line, ExportMetadata& m) {
  const std::size_t colon = comment.find(':');
  if (colon == std::string_view::npos) return;
  const std::string key(trim(comment.substr(0, colon)));
  const std::string_view value = trim(comment.substr(colon + 1));
  if (key == "run_id") m.run_id = value;
  else if (key == "sample_name") m.sample_name = value;
  else if (key == "software_version") {
    std::string_view v = value;
    if (v.starts_with("gonio ")) v.remove_prefix(6);
    m.software_version = v;
  } else if (key == "lit_from") m.lit_from = value;
  else if (key == "btdf_convention") m.btdf_convention = value;
  else if (key == "wavelength_nm") m.wavelength_nm = to_double(value, line, "wavelength_nm");
  else if (key == "detector_solid_angle_sr") m.detector_solid_angle_sr = to_double(value, line, key.c_str());
  else if (key == "sample_index") m.sample_index = to_double(value, line, "sample_index");
  else if (key == "sample_rotation_deg") m.sample_rotation_deg = to_double(value, line, key.c_str());
  else if (key == "isotropic") {
    if (value != "true" && value != "false") fail(line, "isotropic must be true or false");
    m.isotropic = value == "true";
  }
}

}  // namespace

CsvFile parse_csv(std::string_view text) {
  CsvFile file;
  bool columns_seen = false;
  std::size_t number_of_line = 0;
  for (std::string_view raw : lines_of(text)) {
    ++number_of_line;
    const std::string_view line = trim(raw);
    if (line.empty()) continue;
    if (line.front() == '#') {
      read_metadata(line.substr(1), number_of_line, file.metadata);
      continue;
    }
    if (!columns_seen) {
      if (line != kCsvColumns)
        fail(number_of_line, "expected the column line '" + std::string(kCsvColumns) + "'");
      columns_seen = true;
      continue;
    }
    const auto cells = split(line, ",");
    if (cells.size() != 9) fail(number_of_line, "expected 9 comma-separated cells, found " + std::to_string(cells.size()));
    ExportSample s;
    s.theta_i = to_double(cells[0], number_of_line, "theta_i");
    s.theta_o = to_double(cells[1], number_of_line, "theta_o");
    s.phi_o = to_double(cells[2], number_of_line, "phi_o");
    s.side = trim(cells[3]);
    if (s.side != "reflection" && s.side != "transmission")
      fail(number_of_line, "side must be reflection or transmission, not '" + s.side + "'");
    s.bsdf = to_double(cells[4], number_of_line, "bsdf");
    s.sigma = to_double(cells[5], number_of_line, "sigma");
    s.cos_corrected = to_double(cells[6], number_of_line, "cos_corrected");
    const double flags = to_double(cells[7], number_of_line, "flags");
    if (flags < 0 || flags > 4294967295.0 || flags != std::floor(flags))
      fail(number_of_line, "flags must be an unsigned 32-bit integer");
    s.flags = static_cast<std::uint32_t>(flags);
    const std::string_view masked = trim(cells[8]);
    if (masked != "0" && masked != "1") fail(number_of_line, "masked must be 0 or 1");
    s.masked = masked == "1";
    file.samples.push_back(s);
  }
  if (!columns_seen) throw ParseError("no column line: is this a gonio CSV export?");
  return file;
}

ZemaxTable parse_zemax(std::string_view text) {
  ZemaxTable table;
  ExportMetadata ignored;
  const auto all = lines_of(text);
  std::size_t index = 0;
  // The next non-blank, non-comment line, with its 1-based number; comments go to table.comments.
  const auto next = [&](const char* wanted) -> std::pair<std::vector<std::string_view>, std::size_t> {
    while (index < all.size()) {
      const std::string_view line = trim(all[index++]);
      if (line.empty()) continue;
      if (line.front() == '#') {
        const std::string_view body = line.substr(1);
        const std::size_t colon = body.find(':');
        if (colon != std::string_view::npos)
          table.comments[std::string(trim(body.substr(0, colon)))] = std::string(trim(body.substr(colon + 1)));
        continue;
      }
      return {words(line), index};
    }
    throw ParseError(std::string("unexpected end of file: expected ") + wanted);
  };
  const auto keyword = [&](const char* name) {
    auto [w, line] = next(name);
    if (w.empty() || w[0] != name) fail(line, std::string("expected ") + name);
    return std::make_pair(w, line);
  };
  const auto numbers = [&](std::size_t count, const char* what) {
    std::vector<double> xs;
    while (xs.size() < count) {
      auto [w, line] = next(what);
      for (std::string_view x : w) xs.push_back(to_double(x, line, what));
      if (xs.size() > count) fail(line, std::string("more ") + what + " values than the count says");
    }
    return xs;
  };
  const auto counted = [&](const char* name) {
    auto [w, line] = keyword(name);
    if (w.size() != 2) fail(line, std::string(name) + " needs a count");
    return numbers(to_count(w[1], line, name), name);
  };
  {
    auto [w, line] = keyword("Source");
    (void)w;
    (void)line;
  }
  {
    auto [w, line] = keyword("Symmetry");
    if (w.size() != 2) fail(line, "Symmetry needs a value");
    table.symmetry = w[1];
  }
  keyword("SpectralContent");
  {
    auto [w, line] = keyword("ScatterType");
    if (w.size() != 2 || (w[1] != "BTDF" && w[1] != "BRDF")) fail(line, "ScatterType must be BTDF or BRDF");
    table.scatter_type = w[1];
  }
  counted("SampleRotation");
  table.incidences = counted("AngleOfIncidence");
  table.azimuths = counted("ScatterAzimuth");
  table.radials = counted("ScatterRadial");
  keyword("Monochrome");
  if (const auto it = table.comments.find("theta_i_deg"); it != table.comments.end()) {
    for (std::string_view x : words(it->second)) table.source_incidences.push_back(to_double(x, 0, "theta_i_deg"));
    if (table.source_incidences.size() != table.incidences.size())
      throw ParseError("theta_i_deg lists " + std::to_string(table.source_incidences.size()) +
                       " incidences, AngleOfIncidence " + std::to_string(table.incidences.size()));
  }
  keyword("DataBegin");
  for (std::size_t i = 0; i < table.incidences.size(); ++i) {
    auto [w, line] = keyword("TIS");
    if (w.size() != 2) fail(line, "TIS needs one value");
    table.tis.push_back(to_double(w[1], line, "TIS"));
    std::vector<std::vector<double>> rows;
    for (std::size_t a = 0; a < table.azimuths.size(); ++a) {
      auto [cells, row_line] = next("a data row");
      if (cells.size() != table.radials.size())
        fail(row_line, "data row has " + std::to_string(cells.size()) + " values, ScatterRadial says " +
                           std::to_string(table.radials.size()));
      std::vector<double> row;
      for (std::string_view c : cells) row.push_back(to_double(c, row_line, "BSDF"));
      rows.push_back(std::move(row));
    }
    table.values.push_back(std::move(rows));
  }
  keyword("DataEnd");
  return table;
}

PaboptoFile parse_pabopto(std::string_view text) {
  PaboptoFile file;
  bool have_theta = false;
  std::size_t number_of_line = 0;
  for (std::string_view raw : lines_of(text)) {
    ++number_of_line;
    const std::string_view line = trim(raw);
    if (line.empty()) continue;
    if (line.front() == '#') {
      auto w = words(line.substr(1));
      // "#intheta 30" (what pab-opto readers scan for) and "#param intheta 30" alike.
      if (!w.empty() && w[0] == "param") w.erase(w.begin());
      if (w.size() >= 2 && !w[0].ends_with(':')) {
        const std::string key(w[0]);
        const std::string_view value = trim(line.substr(static_cast<std::size_t>(w[1].data() - line.data())));
        file.params[key] = std::string(value);
        if (key == "intheta") {
          file.intheta = to_double(value, number_of_line, "intheta");
          have_theta = true;
        } else if (key == "inphi") {
          file.inphi = to_double(value, number_of_line, "inphi");
        }
      }
      continue;
    }
    const auto w = words(line);
    if (w.size() != 3) fail(number_of_line, "expected 'theta phi value', found " + std::to_string(w.size()) + " fields");
    file.points.push_back({to_double(w[0], number_of_line, "theta"), to_double(w[1], number_of_line, "phi"),
                           to_double(w[2], number_of_line, "BSDF")});
  }
  if (!have_theta) throw ParseError("no '#intheta' line: the incidence of the file is unknown");
  return file;
}

}  // namespace gonio::test
