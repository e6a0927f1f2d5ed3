#include "gonio/daemon/plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <numbers>
#include <sstream>
#include <stdexcept>

#include "gonio/analysis/microfacet.hpp"

#ifdef GONIO_HAVE_CAIRO
#include <cairo.h>
#endif

namespace gonio::daemon {
namespace {

namespace ga = gonio::analysis;
constexpr double kDegree = std::numbers::pi / 180.0;

std::string fixed(double x) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.2f", x);
  return buffer;
}

std::string label(double theta_i) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%g", std::round(theta_i * 1e6) / 1e6);
  return buffer;
}

std::string escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '&') out += "&amp;";
    else if (c == '"') out += "&quot;";
    else out += c;
  }
  return out;
}

const char* colour(std::size_t k) {
  static const char* palette[] = {"#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"};
  return palette[k % 7];
}

ga::Microfacet<double> microfacet(const FitCurve& fit) {
  ga::Microfacet<double> model;
  if (fit.model == "ggx") model.distribution = ga::Distribution::ggx;
  else if (fit.model == "beckmann") model.distribution = ga::Distribution::beckmann;
  else if (fit.model == "phong") model.distribution = ga::Distribution::phong;
  else throw std::invalid_argument("fit model '" + fit.model + "' is not ggx, beckmann or phong");
  model.alpha = fit.alpha;
  if (const auto why = ga::validate(model)) throw std::invalid_argument("fit: " + *why);
  return model;
}

using Groups = std::map<double, std::vector<const ExportSample*>>;

Groups by_incidence(const std::vector<ExportSample>& samples, const std::string& side) {
  Groups groups;
  for (const ExportSample& s : samples)
    if (s.side == side && !s.masked) groups[std::round(s.theta_i * 1e6) / 1e6].push_back(&s);
  for (auto& [theta_i, list] : groups)
    std::sort(list.begin(), list.end(), [](auto* a, auto* b) { return a->theta_o < b->theta_o; });
  return groups;
}

// Frame: plot area and the mapping of data to pixels.
struct Frame {
  double left = 80, right = 0, top = 50, bottom = 0;
  double x_min = -90, x_max = 90, y_min = 0, y_max = 1;
  bool log_y = true;
  double x(double theta) const { return left + (theta - x_min) / (x_max - x_min) * (right - left); }
  double y(double v) const {
    const double t = log_y ? (std::log10(v) - y_min) / (y_max - y_min) : (v - y_min) / (y_max - y_min);
    return bottom - std::clamp(t, -0.05, 1.05) * (bottom - top);
  }
};

void axes(std::ostringstream& out, const Frame& f, const PlotOptions& o, const std::string& y_label) {
  out << "<rect x=\"" << fixed(f.left) << "\" y=\"" << fixed(f.top) << "\" width=\"" << fixed(f.right - f.left)
      << "\" height=\"" << fixed(f.bottom - f.top) << "\" fill=\"none\" stroke=\"black\"/>\n";
  for (double t = -90; t <= 90; t += 30) {
    out << "<text x=\"" << fixed(f.x(t)) << "\" y=\"" << fixed(f.bottom + 18) << "\" text-anchor=\"middle\" "
        << "font-size=\"12\">" << label(t) << "</text>\n";
  }
  if (f.log_y) {
    for (int e = static_cast<int>(std::ceil(f.y_min)); e <= static_cast<int>(std::floor(f.y_max)); ++e) {
      const double py = f.bottom - (e - f.y_min) / (f.y_max - f.y_min) * (f.bottom - f.top);
      out << "<text x=\"" << fixed(f.left - 6) << "\" y=\"" << fixed(py + 4) << "\" text-anchor=\"end\" "
          << "font-size=\"12\">1e" << e << "</text>\n";
    }
  } else {
    const double step = std::max(1.0, std::round((f.y_max - f.y_min) / 6));
    for (double v = std::ceil(f.y_min / step) * step; v <= f.y_max; v += step)
      out << "<text x=\"" << fixed(f.left - 6) << "\" y=\"" << fixed(f.y(v) + 4) << "\" text-anchor=\"end\" "
          << "font-size=\"12\">" << label(v) << "</text>\n";
  }
  out << "<text x=\"" << fixed((f.left + f.right) / 2) << "\" y=\"" << fixed(f.bottom + 40)
      << "\" text-anchor=\"middle\" font-size=\"14\">theta_o (deg)</text>\n"
      << "<text x=\"20\" y=\"" << fixed((f.top + f.bottom) / 2) << "\" text-anchor=\"middle\" font-size=\"14\" "
      << "transform=\"rotate(-90 20 " << fixed((f.top + f.bottom) / 2) << ")\">" << escape(y_label) << "</text>\n"
      << "<text x=\"" << fixed((f.left + f.right) / 2) << "\" y=\"30\" text-anchor=\"middle\" font-size=\"16\">"
      << escape(o.title) << "</text>\n";
}

void critical_marks(std::ostringstream& out, const Frame& f, const PlotOptions& o) {
  // Transmission from air ends at asin(1/n) in the glass for a smooth face; from the glass side
  // the same angle bounds theta_i. Either way it is where an operator looks for the cut-off.
  if (!(o.sample_index > 1)) return;
  const double critical = std::asin(1.0 / o.sample_index) / kDegree;
  for (const double sign : {-1.0, 1.0}) {
    out << "<path id=\"critical" << (sign < 0 ? "-neg" : "-pos") << "\" class=\"critical\" d=\"M "
        << fixed(f.x(sign * critical)) << ' ' << fixed(f.top) << " L " << fixed(f.x(sign * critical)) << ' '
        << fixed(f.bottom) << "\" stroke=\"gray\" stroke-dasharray=\"6 4\" fill=\"none\"/>\n";
  }
  out << "<text x=\"" << fixed(f.x(critical) + 4) << "\" y=\"" << fixed(f.bottom - 6)
      << "\" font-size=\"11\" fill=\"gray\">critical " << fixed(critical) << " deg</text>\n";
}

std::string header(const PlotOptions& o) {
  std::ostringstream out;
  out << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << o.width << "\" height=\"" << o.height
      << "\" viewBox=\"0 0 " << o.width << ' ' << o.height << "\">\n"
      << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n";
  return out.str();
}

void legend(std::ostringstream& out, const Frame& f, std::size_t k, double theta_i) {
  const double y = f.top + 16 + 16 * static_cast<double>(k);
  out << "<text x=\"" << fixed(f.right - 8) << "\" y=\"" << fixed(y) << "\" text-anchor=\"end\" font-size=\"12\" "
      << "fill=\"" << colour(k) << "\">theta_i " << label(theta_i) << " deg</text>\n";
}

}  // namespace

double model_bsdf(const FitCurve& fit, const PlotOptions& o, double theta_i, double theta_o) {
  const ga::Microfacet<double> model = microfacet(fit);
  const double si = o.lit_from == "glass" ? -1.0 : 1.0;
  const double so = o.side == "reflection" ? si : -si;
  const ga::Vec3d wi{-std::sin(theta_i * kDegree), 0, si * std::cos(theta_i * kDegree)};
  const ga::Vec3d wo{std::sin(theta_o * kDegree), 0, so * std::cos(theta_o * kDegree)};
  const double eta_i = si > 0 ? 1.0 : fit.eta, eta_t = si > 0 ? fit.eta : 1.0;
  double f = ga::bsdf(model, wi, wo, eta_i, eta_t);
  // The "transmitted" convention stores f(wo, wi) = f(wi, wo) (eta_i / eta_o)^2 (reciprocity).
  if (o.side == "transmission" && o.btdf_convention == "transmitted") f *= (eta_i / eta_t) * (eta_i / eta_t);
  return f;
}

std::string plot_svg(const std::vector<ExportSample>& samples, const PlotOptions& o) {
  const Groups groups = by_incidence(samples, o.side);
  double lo = std::numeric_limits<double>::infinity(), hi = 0;
  for (const auto& [theta_i, list] : groups)
    for (const ExportSample* s : list)
      if (s->bsdf > 0) {
        lo = std::min(lo, s->bsdf);
        hi = std::max(hi, s->bsdf + s->sigma);
      }
  if (!(hi > 0)) throw std::invalid_argument("no positive unmasked " + o.side + " sample to plot");
  if (o.fit) (void)microfacet(*o.fit);  // refuse a bad fit before drawing anything
  Frame f;
  f.right = o.width - 20.0;
  f.bottom = o.height - 60.0;
  // Log axis: whole decades around the data, at most 8 below the peak (noise floor readings
  // can be tiny positive numbers that would squash the lobe).
  f.y_max = std::ceil(std::log10(hi));
  f.y_min = std::max(std::floor(std::log10(lo)), f.y_max - 8);
  if (f.y_min >= f.y_max) f.y_min = f.y_max - 1;
  std::ostringstream out;
  out << header(o);
  axes(out, f, o, o.side == "reflection" ? "BRDF (1/sr)" : "BTDF (1/sr)");
  critical_marks(out, f, o);
  std::size_t k = 0;
  for (const auto& [theta_i, list] : groups) {
    const std::string id = label(theta_i);
    std::ostringstream line, bars;
    bool first = true;
    for (const ExportSample* s : list) {
      if (!(s->bsdf > 0)) continue;  // a log axis cannot show zero or negative (noise) readings
      line << (first ? "M " : " L ") << fixed(f.x(s->theta_o)) << ' ' << fixed(f.y(s->bsdf));
      first = false;
      const double low = std::max(s->bsdf - s->sigma, std::pow(10.0, f.y_min));
      bars << " M " << fixed(f.x(s->theta_o)) << ' ' << fixed(f.y(low)) << " L " << fixed(f.x(s->theta_o)) << ' '
           << fixed(f.y(s->bsdf + s->sigma));
    }
    out << "<path id=\"measured-" << id << "\" class=\"measured\" d=\"" << line.str() << "\" stroke=\""
        << colour(k) << "\" stroke-width=\"0\" fill=\"none\" marker=\"none\"/>\n"
        << "<path id=\"errors-" << id << "\" class=\"errors\" d=\"" << bars.str() << "\" stroke=\"" << colour(k)
        << "\" fill=\"none\"/>\n";
    // Points as small circles along the measured path (the path itself carries no line).
    for (const ExportSample* s : list)
      if (s->bsdf > 0)
        out << "<circle cx=\"" << fixed(f.x(s->theta_o)) << "\" cy=\"" << fixed(f.y(s->bsdf))
            << "\" r=\"2.5\" fill=\"" << colour(k) << "\"/>\n";
    if (o.fit) {
      std::ostringstream model;
      bool started = false;
      for (double t = -89.5; t <= 89.5; t += 0.5) {
        const double v = model_bsdf(*o.fit, o, theta_i, t);
        if (!(v > 0)) {
          started = false;  // a gap (e.g. past the critical angle) breaks the line
          continue;
        }
        model << (started ? " L " : " M ") << fixed(f.x(t)) << ' ' << fixed(f.y(v));
        started = true;
      }
      out << "<path id=\"fit-" << id << "\" class=\"fit\" d=\"" << model.str() << "\" stroke=\"" << colour(k)
          << "\" stroke-width=\"1.5\" fill=\"none\"/>\n";
    }
    legend(out, f, k, theta_i);
    ++k;
  }
  out << "</svg>\n";
  return out.str();
}

std::string residual_svg(const std::vector<ExportSample>& samples, const PlotOptions& o) {
  if (!o.fit) throw std::invalid_argument("a residual plot needs a fit (--fit)");
  const Groups groups = by_incidence(samples, o.side);
  if (groups.empty()) throw std::invalid_argument("no unmasked " + o.side + " sample to plot");
  struct Residual {
    double theta_o, value;
  };
  std::map<double, std::vector<Residual>> residuals;
  double extent = 3;
  for (const auto& [theta_i, list] : groups)
    for (const ExportSample* s : list) {
      // A zero sigma would make the residual infinite: such points carry no weight, skip them.
      if (!(s->sigma > 0)) continue;
      const double r = (s->bsdf - model_bsdf(*o.fit, o, theta_i, s->theta_o)) / s->sigma;
      residuals[theta_i].push_back({s->theta_o, r});
      extent = std::max(extent, std::min(std::abs(r), 50.0));
    }
  Frame f;
  f.right = o.width - 20.0;
  f.bottom = o.height - 60.0;
  f.log_y = false;
  f.y_min = -extent;
  f.y_max = extent;
  std::ostringstream out;
  out << header(o);
  axes(out, f, o, "(measured - model) / sigma");
  out << "<path id=\"zero\" class=\"zero\" d=\"M " << fixed(f.left) << ' ' << fixed(f.y(0)) << " L "
      << fixed(f.right) << ' ' << fixed(f.y(0)) << "\" stroke=\"gray\" fill=\"none\"/>\n";
  critical_marks(out, f, o);
  std::size_t k = 0;
  for (const auto& [theta_i, list] : residuals) {
    std::ostringstream line;
    for (std::size_t n = 0; n < list.size(); ++n)
      line << (n ? " L " : "M ") << fixed(f.x(list[n].theta_o)) << ' ' << fixed(f.y(list[n].value));
    out << "<path id=\"residual-" << label(theta_i) << "\" class=\"residual\" d=\"" << line.str()
        << "\" stroke=\"" << colour(k) << "\" fill=\"none\"/>\n";
    legend(out, f, k, theta_i);
    ++k;
  }
  out << "</svg>\n";
  return out.str();
}

namespace {

// Value of attribute `name` in one element's text, or "".
std::string attribute(const std::string& element, const std::string& name) {
  const std::string key = " " + name + "=\"";
  const std::size_t at = element.find(key);
  if (at == std::string::npos) return "";
  const std::size_t start = at + key.size();
  return element.substr(start, element.find('"', start) - start);
}

double number_of(const std::string& element, const std::string& name, double fallback = 0) {
  const std::string v = attribute(element, name);
  return v.empty() ? fallback : std::stod(v);
}

std::string unescape(std::string s) {
  for (const auto& [from, to] : {std::pair<std::string, std::string>{"&lt;", "<"}, {"&gt;", ">"}, {"&quot;", "\""}, {"&amp;", "&"}}) {
    for (std::size_t at = s.find(from); at != std::string::npos; at = s.find(from, at + to.size()))
      s.replace(at, from.size(), to);
  }
  return s;
}

}  // namespace

#ifdef GONIO_HAVE_CAIRO
namespace {

void set_colour(cairo_t* cr, const std::string& hex) {
  if (hex.size() != 7 || hex[0] != '#') {
    cairo_set_source_rgb(cr, hex == "white" ? 1 : (hex == "gray" ? 0.5 : 0), hex == "white" ? 1 : (hex == "gray" ? 0.5 : 0),
                         hex == "white" ? 1 : (hex == "gray" ? 0.5 : 0));
    return;
  }
  const auto channel = [&](std::size_t at) { return std::stoi(hex.substr(at, 2), nullptr, 16) / 255.0; };
  cairo_set_source_rgb(cr, channel(1), channel(3), channel(5));
}

cairo_status_t append(void* closure, const unsigned char* data, unsigned int length) {
  static_cast<std::string*>(closure)->append(reinterpret_cast<const char*>(data), length);
  return CAIRO_STATUS_SUCCESS;
}

}  // namespace

std::string svg_to_png(const std::string& svg) {
  const std::size_t head = svg.find("<svg ");
  if (head == std::string::npos) throw std::invalid_argument("not an SVG written by plot_svg");
  const std::string root = svg.substr(head, svg.find('>', head) - head);
  const int width = static_cast<int>(number_of(root, "width", 800)), height = static_cast<int>(number_of(root, "height", 560));
  cairo_surface_t* surface = cairo_image_surface_create(CAIRO_FORMAT_ARGB32, width, height);
  cairo_t* cr = cairo_create(surface);
  std::size_t at = svg.find('>', head);
  while ((at = svg.find('<', at)) != std::string::npos) {
    const std::size_t end = svg.find('>', at);
    const std::string element = svg.substr(at, end - at);
    at = end;
    const std::string stroke = attribute(element, "stroke"), fill = attribute(element, "fill");
    if (element.starts_with("<rect")) {
      const bool full = attribute(element, "width") == "100%";
      cairo_rectangle(cr, full ? 0 : number_of(element, "x"), full ? 0 : number_of(element, "y"),
                      full ? width : number_of(element, "width"), full ? height : number_of(element, "height"));
      if (!fill.empty() && fill != "none") {
        set_colour(cr, fill);
        cairo_fill_preserve(cr);
      }
      if (!stroke.empty()) {
        set_colour(cr, stroke);
        cairo_set_line_width(cr, 1);
        cairo_stroke_preserve(cr);
      }
      cairo_new_path(cr);
    } else if (element.starts_with("<path")) {
      std::istringstream d(attribute(element, "d"));
      std::string command;
      double x = 0, y = 0;
      while (d >> command >> x >> y) {
        if (command == "M") cairo_move_to(cr, x, y);
        else cairo_line_to(cr, x, y);
      }
      const double line_width = number_of(element, "stroke-width", 1);
      if (line_width > 0 && !stroke.empty()) {
        set_colour(cr, stroke);
        cairo_set_line_width(cr, line_width);
        if (!attribute(element, "stroke-dasharray").empty()) {
          const double dashes[] = {6, 4};
          cairo_set_dash(cr, dashes, 2, 0);
        }
        cairo_stroke(cr);
        cairo_set_dash(cr, nullptr, 0, 0);
      }
      cairo_new_path(cr);
    } else if (element.starts_with("<circle")) {
      cairo_arc(cr, number_of(element, "cx"), number_of(element, "cy"), number_of(element, "r"), 0, 2 * std::numbers::pi);
      set_colour(cr, fill);
      cairo_fill(cr);
    } else if (element.starts_with("<text")) {
      const std::size_t close = svg.find("</text>", at);
      const std::string content = unescape(svg.substr(at + 1, close - at - 1));
      cairo_set_font_size(cr, number_of(element, "font-size", 12));
      cairo_text_extents_t extents;
      cairo_text_extents(cr, content.c_str(), &extents);
      double x = number_of(element, "x");
      const std::string anchor = attribute(element, "text-anchor");
      if (anchor == "middle") x -= extents.x_advance / 2;
      if (anchor == "end") x -= extents.x_advance;
      set_colour(cr, fill.empty() ? "black" : fill);
      cairo_save(cr);
      if (!attribute(element, "transform").empty()) {
        // The only transform written is the y label's rotate(-90 x y).
        cairo_translate(cr, number_of(element, "x"), number_of(element, "y"));
        cairo_rotate(cr, -std::numbers::pi / 2);
        cairo_translate(cr, -number_of(element, "x"), -number_of(element, "y"));
      }
      cairo_move_to(cr, x, number_of(element, "y"));
      cairo_show_text(cr, content.c_str());
      cairo_restore(cr);
    }
  }
  std::string png;
  const cairo_status_t status = cairo_surface_write_to_png_stream(surface, append, &png);
  cairo_destroy(cr);
  cairo_surface_destroy(surface);
  if (status != CAIRO_STATUS_SUCCESS) throw std::runtime_error(std::string("cairo: ") + cairo_status_to_string(status));
  return png;
}
#else
std::string svg_to_png(const std::string&) {
  throw std::invalid_argument("PNG output needs cairo, which this build did not find: install libcairo2-dev "
                              "(scripts/setup.sh) and reconfigure, or write .svg");
}
#endif

}  // namespace gonio::daemon
