#include "hardware.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <thread>

#include "gonio/drivers/meters.hpp"
#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/drivers/serial_transport.hpp"
#include "gonio/drivers/tcp_transport.hpp"
#include "gonio/drivers/usbtmc_transport.hpp"

namespace gonio::goniod {
namespace {

namespace gd = gonio::drivers;
namespace gm = gonio::drivers::modbus;
namespace gp = gonio::protocol;

gd::DeviceError config_error(const std::string& message) {
  gd::DeviceError e;
  e.kind = gd::ErrorKind::invalid_argument;
  e.message = message;
  return e;
}

// The detector's transport from its rig-file table. Throws nothing: a bad endpoint was refused
// when the rig file was parsed.
std::unique_ptr<gd::LineTransport> make_transport(const gp::DetectorConfig& c) {
  switch (c.transport) {
    case gp::DetectorTransport::tcp: {
      auto options = gd::parse_tcp_endpoint(c.endpoint);
      gd::TcpTransportOptions o = options ? *options : gd::TcpTransportOptions{};
      o.terminator = gp::terminator_bytes(c.terminator);
      return std::make_unique<gd::TcpTransport>(o);
    }
    case gp::DetectorTransport::serial: {
      auto options = gd::parse_serial_endpoint(c.endpoint);
      gd::SerialTransportOptions o = options ? *options : gd::SerialTransportOptions{};
      if (c.baud > 0) o.baud = c.baud;
      o.terminator = gp::terminator_bytes(c.terminator);
      return std::make_unique<gd::SerialTransport>(o);
    }
    case gp::DetectorTransport::usbtmc: {
      auto options = gd::parse_usbtmc_endpoint(c.endpoint);
      return std::make_unique<gd::UsbtmcTransport>(options ? *options : gd::UsbtmcTransportOptions{});
    }
  }
  return nullptr;
}

gd::MeterDialect dialect_of(gp::MeterDialect dialect) {
  switch (dialect) {
    case gp::MeterDialect::gonio_scpi: return gd::MeterDialect::gonio_scpi;
    case gp::MeterDialect::keithley_picoammeter: return gd::MeterDialect::keithley_picoammeter;
    case gp::MeterDialect::thorlabs_power_meter: return gd::MeterDialect::thorlabs_power_meter;
    case gp::MeterDialect::srs_lockin: return gd::MeterDialect::srs_lockin;
  }
  return gd::MeterDialect::gonio_scpi;
}

}  // namespace

gd::ScpiDetectorOptions detector_options(const gp::DetectorConfig& c, double time_scale) {
  gd::ScpiDetectorOptions options;
  options.identity_prefix = c.identity;
  options.range_settle = c.range_settle / time_scale;
  options.timeout = c.timeout;  // a wall-clock deadline: a faster clock only answers sooner
  options.unit = gp::to_string(c.unit);
  return options;
}

gd::MeterModel meter_model(const gp::MeterProfile& profile) {
  gd::MeterModel model;
  model.name = profile.name;
  model.dialect = dialect_of(profile.dialect);
  model.description = profile.description;
  model.unit = gp::to_string(profile.units.front());
  model.identity = profile.identity;
  model.models = profile.models;
  model.overflow = profile.overflow;
  model.zero_tolerance = profile.zero_tolerance;
  model.commands = profile.commands;
  model.nplc_min = profile.nplc_min;
  model.nplc_max_50hz = profile.nplc_max_50hz;
  model.nplc_max_60hz = profile.nplc_max_60hz;
  model.average_max_count = profile.average_max_count;
  for (const gp::UsbProduct& product : profile.usb_products) model.usb_products.emplace_back(product.product_id, product.name);
  return model;
}

gd::MeterOptions meter_options(const gp::DetectorConfig& c, const gp::Rig& rig, double time_scale,
                               const std::string& table) {
  gd::MeterOptions options;
  options.table = table;
  options.identity_prefix = c.identity;
  for (const std::string& name : gp::meter_profile_names())
    if (name != c.model) options.other_models.emplace_back(name, gp::find_meter_profile(name)->identity);
  options.ranges = c.ranges;
  options.range_settle = c.range_settle / time_scale;  // rig seconds: the driver waits wall seconds
  options.timeout = c.timeout;
  options.line_frequency = c.line_frequency;
  options.wavelength = rig.sample.wavelength;
  options.average_sample_time = c.average_sample_time;
  if (c.transport == gp::DetectorTransport::usbtmc) {
    if (auto usb = gd::parse_usbtmc_endpoint(c.endpoint)) options.usb_product_id = usb->product_id;
  }
  return options;
}

std::unique_ptr<gd::Detector> make_detector(const gp::DetectorConfig& c, const gp::Rig& rig, double time_scale,
                                            const std::string& table) {
  const gp::MeterProfile* profile = gp::find_meter_profile(c.model);
  if (profile == nullptr) return nullptr;  // parse_rig refused an unknown model
  return gd::make_meter(meter_model(*profile), make_transport(c), meter_options(c, rig, time_scale, table));
}

Hardware::Hardware(const gp::Rig& rig, gd::LogSink log, double time_scale) : rig_(rig) {
  // One link per distinct endpoint: axes on one controller box (or one RTU line) share its
  // connection, and the rig file makes them agree on its line settings.
  std::vector<std::string> endpoints;
  for (const gp::AxisConfig& axis : rig.axes) {
    const std::string key = std::string(gp::to_string(axis.driver)) + " " + axis.endpoint;
    size_t index = 0;
    while (index < endpoints.size() && endpoints[index] != key) ++index;
    if (index == endpoints.size()) {
      endpoints.push_back(key);
      gm::LinkOptions options;
      options.log = log;
      options.response_timeout = std::chrono::milliseconds(std::lround(axis.response_timeout * 1000.0));
      gd::Result<std::shared_ptr<gm::ModbusLink>> link = [&] {
        if (axis.driver == gp::AxisDriver::modbus_tcp) {
          const gp::HostPort hp = gp::split_host_port(axis.endpoint);
          return gm::ModbusLink::tcp(gm::TcpEndpoint{hp.host, hp.port}, options);
        }
        gm::RtuEndpoint rtu;
        rtu.device = axis.endpoint;
        rtu.baud = axis.baud;
        rtu.parity = axis.parity;
        rtu.data_bits = axis.data_bits;
        rtu.stop_bits = axis.stop_bits;
        if (axis.frame_gap) options.rtu_frame_gap = std::chrono::microseconds(std::lround(*axis.frame_gap * 1e6));
        return gm::ModbusLink::rtu(rtu, options);
      }();
      links_.push_back(link ? *link : nullptr);
    }
    axis_link_.push_back(index);
    // The axis speaks its profile (built in or its own file, overrides applied: the rig file's).
    gm::AxisScale scale;
    scale.steps_per_degree = axis.steps_per_radian * (3.14159265358979323846 / 180.0);
    scale.home_position = axis.home_position;
    axes_.push_back(links_[index] ? std::make_unique<gm::ModbusAxis>(links_[index], axis.unit, axis.controller, scale)
                                  : nullptr);
  }
  detector_ = make_detector(rig.detector, rig, time_scale, "[detector]");
  if (rig.monitor) monitor_ = make_detector(rig.monitor->instrument, rig, time_scale, "[monitor]");
}

Status Hardware::connect() {
  for (size_t k = 0; k < axes_.size(); ++k) {
    const gp::AxisConfig& c = rig_.axes[k];
    if (!axes_[k]) return config_error("axis " + c.name + ": its link could not be created");
    gd::AxisSettings s;
    s.speed = c.speed;
    s.acceleration = c.acceleration;
    s.soft_min = c.soft_limits.min;
    s.soft_max = c.soft_limits.max;
    s.backlash = c.backlash;
    s.backlash_side = c.backlash_side == gp::BacklashSide::below ? +1 : -1;
    s.in_position_window = c.in_position_window;
    s.require_homed = true;
    if (auto st = axes_[k]->configure(s); !st) {
      gd::DeviceError e = st.error();
      e.message = "axis " + describe_axis(k) + ": " + e.message +
                  " (check that the controller is powered and the rig file's endpoint and unit)";
      return e;
    }
  }
  // An instrument that was power-cycled leaves a stale connection: the first query finds it closed
  // and the transport reconnects on the next one.
  auto configure = [](gd::Detector& d) {
    auto info = d.configure();
    if (!info && info.error().kind == gd::ErrorKind::disconnected) info = d.configure();
    return info;
  };
  if (!detector_) return config_error("detector: no driver for model " + rig_.detector.model);
  if (auto info = configure(*detector_); !info) {
    gd::DeviceError e = info.error();
    e.message = "detector: " + e.message + " (check the detector's cable, power and the rig file's [detector])";
    return e;
  } else if (info->full_scale.size() != rig_.detector.ranges.size()) {
    return config_error("detector reports " + std::to_string(info->full_scale.size()) +
                        " ranges but the rig file lists " + std::to_string(rig_.detector.ranges.size()) +
                        ": correct [detector] ranges and gains");
  } else {
    detector_info_ = *info;
  }
  if (monitor_) {
    if (auto info = configure(*monitor_); !info) {
      gd::DeviceError e = info.error();
      e.message = "beam monitor: " + e.message + " (check the rig file's [monitor])";
      return e;
    } else {
      monitor_info_ = *info;
    }
  }
  return gd::ok_status();
}

Status Hardware::home_all(double timeout_seconds, const std::function<bool()>& cancelled) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_seconds);
  for (size_t k = 0; k < axes_.size(); ++k) {
    if (rig_.axes[k].absolute_encoder) continue;
    if (auto st = axes_[k]->clear_faults(); !st) return st;
    auto st = axes_[k]->home();
    // A controller still busy (homing ordered by a goniod that was killed, say) refuses with a
    // retryable exception: let it finish its motion, then home again (or keep its fresh homing).
    while (!st && st.error().retryable && std::chrono::steady_clock::now() < deadline) {
      if (cancelled && cancelled()) return st;
      auto state = axes_[k]->poll();
      if (!state) return state.error();
      if (!state->moving) st = axes_[k]->home();
      else std::this_thread::sleep_for(std::chrono::milliseconds(2));  // poll period
    }
    if (!st) return st;
  }
  while (true) {
    bool all = true;
    for (size_t k = 0; k < axes_.size(); ++k) {
      auto state = axes_[k]->poll();
      if (!state) return state.error();
      if (state->faults.any()) {
        gd::DeviceError e;
        e.kind = gd::ErrorKind::device_fault;
        e.message = "axis " + describe_axis(k) + " faulted while homing: check the home switch and limits";
        return e;
      }
      if (!state->homed || state->moving) all = false;
    }
    if (all) return gd::ok_status();
    if (cancelled && cancelled()) {
      gd::DeviceError e;
      e.kind = gd::ErrorKind::invalid_argument;
      e.message = "homing cancelled";
      return e;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      gd::DeviceError e;
      e.kind = gd::ErrorKind::timeout;
      e.retryable = true;
      e.message = "homing did not finish in time: check that every axis can reach its home switch";
      return e;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));  // poll period, not a readiness wait
  }
}

bool EstopReport::all_confirmed() const {
  return std::all_of(axes.begin(), axes.end(), [](const AxisStopResult& a) { return a.confirmed; });
}

std::string EstopReport::summary() const {
  if (all_confirmed()) return "every axis stopped (each controller confirmed)";
  std::string out = "NOT CONFIRMED:";
  for (const auto& a : axes)
    if (!a.confirmed) out += " " + a.axis + " (" + a.controller + ": " + a.error + ");";
  out += " stop those axes by hand (the controller's stop input or its motor power)";
  return out;
}

EstopReport Hardware::emergency_stop() {
  EstopReport report;
  report.axes.resize(axes_.size());
  const auto t0 = std::chrono::steady_clock::now();
  auto stop_axis = [&](std::size_t k) {
    AxisStopResult& r = report.axes[k];
    r.axis = rig_.axes[k].name;
    r.controller = "unit " + std::to_string(rig_.axes[k].unit) + ", " + rig_.axes[k].endpoint;
    if (!axes_[k]) {
      r.error = "its link could not be created, so goniod never reached it";
    } else if (auto st = axes_[k]->emergency_stop(); st) {
      r.confirmed = true;
    } else {
      r.error = st.error().describe();
    }
    r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  // Every axis refuses new moves first: on one link the stops go out in a row, and a move of the
  // second axis must not slip in while the first one's stop is on the wire.
  for (auto& axis : axes_)
    if (axis) axis->hold_for_emergency_stop();
  // One thread a link: a stop never waits for another controller's. On one link the stops go
  // out in a row (they share the wire), in the rig file's order.
  std::vector<std::vector<std::size_t>> by_link(links_.size() + 1);
  for (std::size_t k = 0; k < axes_.size(); ++k)
    by_link[k < axis_link_.size() ? axis_link_[k] : links_.size()].push_back(k);
  std::vector<std::thread> threads;
  for (std::size_t l = 1; l < by_link.size(); ++l)
    if (!by_link[l].empty())
      threads.emplace_back([&, l] {
        for (std::size_t k : by_link[l]) stop_axis(k);
      });
  for (std::size_t k : by_link[0]) stop_axis(k);  // the first link on this thread
  for (auto& t : threads) t.join();
  return report;
}

void Hardware::release_emergency_stop() {
  for (auto& axis : axes_)
    if (axis) axis->release_emergency_stop();
}

namespace {
std::string describe_instrument(const char* what, const gd::DetectorInfo& info) {
  std::string out = std::string(what) + " " + info.identity;
  if (!info.sensor.empty()) out += ", sensor " + info.sensor;
  if (!info.notes.empty()) out += " (" + info.notes + ")";
  return out;
}
}  // namespace

std::string Hardware::instruments() const {
  std::string out;
  if (detector_info_) out += describe_instrument("detector", *detector_info_);
  if (monitor_info_) out += (out.empty() ? "" : "; ") + describe_instrument("monitor", *monitor_info_);
  return out;
}

std::string Hardware::describe_axis(size_t k) const {
  const gp::AxisConfig& c = rig_.axes[k];
  return c.name + " (unit " + std::to_string(c.unit) + ", " + c.endpoint + ")";
}

std::uint64_t Hardware::link_trouble() const {
  std::uint64_t total = 0;
  for (const auto& link : links_) {
    if (!link) continue;
    const auto stats = link->stats();
    total += stats.retries + stats.reconnects + stats.failures;
  }
  return total;
}

std::string Hardware::link_stats() const {
  std::string out;
  for (const auto& link : links_)
    if (link) out += link->name() + ": " + link->stats().summary() + "\n";
  return out;
}

}  // namespace gonio::goniod
