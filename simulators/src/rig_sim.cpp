// Composition of the simulated rig (rig_sim.hpp).
#include "gonio/sim/rig_sim.hpp"

#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <map>
#include <numbers>
#include <stdexcept>

namespace gonio::sim {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;

SimAxisConfig axis_config(const protocol::AxisConfig& axis, const SimulatorConfig& sim,
                          std::uint64_t seed) {
  SimAxisConfig config;
  config.name = axis.name;
  config.unit = axis.unit;
  config.steps_per_degree = axis.steps_per_radian * kDegree;
  config.speed = axis.speed / kDegree;
  config.acceleration = axis.acceleration / kDegree;
  config.hard_min = axis.hard_limits.min / kDegree;
  config.hard_max = axis.hard_limits.max / kDegree;
  config.home_position = axis.home_position / kDegree;
  config.backlash = axis.backlash / kDegree;
  config.encoder_noise = sim.encoder_noise / kDegree;
  config.following_error = sim.following_error / kDegree;
  config.in_position_window = axis.in_position_window / kDegree;
  config.initial_position = axis.home_position / kDegree;  // powered up parked at home
  config.profile = axis.controller;  // the family, map and word order the rig file gives the axis
  config.seed = seed;
  return config;
}

// A serial endpoint the simulator may own as a symlink to its pty: absent or already a symlink,
// in a folder that exists. A real device node is left alone.
bool can_link(const std::string& path) {
  std::error_code error;
  const std::filesystem::path p(path);
  if (!std::filesystem::is_directory(p.parent_path().empty() ? "." : p.parent_path(), error))
    return false;
  const auto status = std::filesystem::symlink_status(p, error);
  return status.type() == std::filesystem::file_type::not_found ||
         status.type() == std::filesystem::file_type::symlink;
}

}  // namespace

// The instrument's twin from its rig table and its model's profile (the one the driver reads):
// identity (the profile's real *IDN? with this twin's serial), ranges, terminator, the model's
// limits. [simulator] gives the input's noise, in the instrument's unit.
SimDetectorConfig twin_config(const protocol::DetectorConfig& detector, const protocol::Rig& rig,
                              const SimulatorConfig& sim, const std::string& serial) {
  const protocol::MeterProfile* profile = protocol::find_meter_profile(detector.model);
  if (profile == nullptr) throw std::invalid_argument("no meter profile named " + detector.model);
  SimDetectorConfig config;
  switch (profile->dialect) {
    case protocol::MeterDialect::gonio_scpi: {
      config.dialect = SimDialect::gonio_scpi;
      const std::string identity = detector.identity.empty() ? "GONIO,PD-300" : detector.identity;
      config.identity = identity + "," + serial + ",0.1";
      break;
    }
    case protocol::MeterDialect::keithley_picoammeter:
    case protocol::MeterDialect::thorlabs_power_meter: {
      config.dialect = profile->dialect == protocol::MeterDialect::keithley_picoammeter ? SimDialect::keithley
                                                                                         : SimDialect::thorlabs;
      // "MAKER,MODEL,SERIAL,FIRMWARE": the real unit's reply with the twin's serial number.
      std::string idn = profile->idn;
      const auto first = idn.find(',');
      const auto second = first == std::string::npos ? first : idn.find(',', first + 1);
      const auto third = second == std::string::npos ? second : idn.find(',', second + 1);
      if (third != std::string::npos) idn.replace(second + 1, third - second - 1, serial);
      config.identity = idn;
      break;
    }
    case protocol::MeterDialect::srs_lockin:
      throw std::invalid_argument("gonio-sim has no twin of the " + detector.model + " yet");
  }
  config.full_scale = detector.ranges;
  config.gains = detector.gains;
  config.range_settle = detector.range_settle;
  config.dark_current = sim.dark_current;
  config.read_noise = sim.read_noise;
  config.relative_noise = sim.relative_noise;
  config.shot_noise = sim.shot_noise;
  config.shot_noise_amperes = detector.unit == protocol::SignalUnit::ampere;
  config.terminator = protocol::terminator_bytes(detector.terminator);
  if (detector.line_frequency > 0) config.line_frequency = detector.line_frequency;
  config.nplc_min = profile->nplc_min > 0 ? profile->nplc_min : config.nplc_min;
  config.nplc_max_50hz = profile->nplc_max_50hz > 0 ? profile->nplc_max_50hz : config.nplc_max_50hz;
  config.nplc_max_60hz = profile->nplc_max_60hz > 0 ? profile->nplc_max_60hz : config.nplc_max_60hz;
  if (profile->overflow) config.overflow = *profile->overflow;
  config.voltage_source = profile->has_command("source_off");
  config.sensor_identity = profile->sensor_idn;
  if (detector.average_sample_time > 0) config.average_sample_time = detector.average_sample_time;
  if (profile->average_max_count > 0) config.average_max_count = profile->average_max_count;
  config.source_wavelength = rig.sample.wavelength * 1e9;
  return config;
}

RigSim::RigSim(protocol::Rig rig, RigSimOptions options)
    : rig_(std::move(rig)), options_(std::move(options)), clock_(options_.time_scale) {
  if (!(options_.time_scale > 0)) throw std::invalid_argument("time scale must be positive");
  served_ = rig_;
  const SimulatorConfig& sim = options_.simulator;
  model_ = options_.model.value_or(sim.model);
  alpha_ = options_.alpha.value_or(sim.alpha);
  lit_from_ = options_.lit_from.value_or(sim.lit_from.value_or(rig_.sample.lit_from));
  const double eta = options_.eta.value_or(sim.eta.value_or(rig_.sample.index));

  if (!options_.faults_path.empty()) faults_ = FaultScript::load(options_.faults_path, options_.seed);
  log_ = options_.command_log_path.empty() ? std::make_unique<CommandLog>()
                                           : std::make_unique<CommandLog>(options_.command_log_path);

  // A scripted alarm must be one the axes it may hit can raise (their profile's alarm_bits).
  for (const Fault& fault : faults_.faults()) {
    if (fault.kind != FaultKind::axis_alarm) continue;
    bool any = false;
    for (const protocol::AxisConfig& axis : rig_.axes) {
      if (fault.unit && *fault.unit != axis.unit) continue;
      if (axis.controller.alarm_bits.count(fault.alarm)) {
        any = true;
      } else if (fault.unit) {
        std::string known;
        for (const auto& [key, bit] : axis.controller.alarm_bits) known += (known.empty() ? "" : ", ") + key;
        throw std::invalid_argument("fault script: axis.alarm \"" + fault.alarm + "\" for unit " +
                                    std::to_string(*fault.unit) + ": axis '" + axis.name + "' (profile " +
                                    axis.controller.name + ") has no such alarm" +
                                    (known.empty() ? " (its family has no alarm word: use axis.stall or axis.limit)"
                                                   : "; its alarms: " + known));
      }
    }
    if (!any)
      throw std::invalid_argument("fault script: axis.alarm \"" + fault.alarm +
                                  "\": no axis of the rig has that alarm (give a unit whose profile names it)");
  }

  // Axes, then their servers: one TCP server per distinct endpoint, one pty per RTU line (its
  // axes are the line's slaves: the rig file made them agree on its settings).
  std::map<std::string, std::vector<SimAxis*>> tcp_groups;
  std::vector<std::string> tcp_order;
  std::map<std::string, std::vector<std::size_t>> rtu_lines;  // device -> axes (rig order)
  std::vector<std::string> rtu_order;
  for (std::size_t i = 0; i < rig_.axes.size(); ++i) {
    const protocol::AxisConfig& axis = rig_.axes[i];
    axes_.push_back(std::make_unique<SimAxis>(axis_config(axis, sim, options_.seed * 1000 + i + 1),
                                              clock_, log_.get(), &faults_));
    if (axis.driver == protocol::AxisDriver::modbus_tcp) {
      if (!tcp_groups.count(axis.endpoint)) tcp_order.push_back(axis.endpoint);
      tcp_groups[axis.endpoint].push_back(axes_.back().get());
    } else {
      const std::string line = protocol::normalised_endpoint(axis.driver, axis.endpoint);
      if (!rtu_lines.count(line)) rtu_order.push_back(line);
      rtu_lines[line].push_back(i);
    }
  }
  ModbusServerOptions modbus_options;
  modbus_options.rtu_baud = sim.rtu_baud;
  modbus_ = std::make_unique<ModbusServer>(clock_, &faults_, modbus_options);
  modbus_tcp_ = nlohmann::json::array();
  modbus_rtu_ = nlohmann::json::array();
  for (const std::string& endpoint : tcp_order) {
    const protocol::HostPort at = protocol::split_host_port(endpoint);
    const int port = modbus_->add_tcp(tcp_groups[endpoint], at.host, at.port);
    const std::string actual = at.host + ":" + std::to_string(port);
    nlohmann::json units = nlohmann::json::array(), names = nlohmann::json::array();
    for (SimAxis* axis : tcp_groups[endpoint]) {
      units.push_back(axis->unit());
      names.push_back(axis->name());
    }
    modbus_tcp_.push_back({{"endpoint", actual}, {"units", units}, {"axes", names}});
    for (auto& axis : served_.axes)
      if (axis.driver == protocol::AxisDriver::modbus_tcp && axis.endpoint == endpoint) axis.endpoint = actual;
  }
  for (const std::string& line : rtu_order) {
    const std::vector<std::size_t>& members = rtu_lines[line];
    const protocol::AxisConfig& first = rig_.axes[members.front()];
    RtuLineSettings settings;
    settings.baud = first.baud;
    settings.parity = first.parity;
    settings.data_bits = first.data_bits;
    settings.stop_bits = first.stop_bits;
    std::vector<SimAxis*> on_line;
    for (std::size_t i : members) on_line.push_back(axes_[i].get());
    const std::string path = modbus_->add_rtu_line(on_line, settings);
    for (std::size_t i : members) {
      modbus_rtu_.push_back({{"path", path}, {"unit", rig_.axes[i].unit}, {"axis", rig_.axes[i].name},
                             {"baud", rig_.axes[i].baud}});
      served_.axes[i].endpoint = path;
    }
  }

  // Ground truth and the instruments that read it.
  optics_ = std::make_unique<Optics>(
      [&] {
        OpticsConfig config = optics_from_rig(rig_, sim, model_, alpha_, eta, faults_.source_drift_rate());
        config.tolerance = options_.aperture_tolerance;
        config.truth = options_.truth;
        config.truth.seed = options_.seed;
        // The random walk's own error well below what the detector adds to every reading.
        if (sim.relative_noise > 0) config.truth.target_relative_error = 0.1 * sim.relative_noise;
        return config;
      }());
  detector_ = std::make_unique<SimDetector>(
      twin_config(rig_.detector, rig_, sim, "SIM0001"), clock_, faults_,
      [this] { return true_current(); }, nullptr, options_.seed * 7919 + 1);
  detector_io_ = start_instrument(*detector_, rig_.detector);
  served_.detector.endpoint = served_endpoint(rig_.detector, detector_io_);
  if (rig_.monitor) {
    const double ratio = rig_.monitor->ratio;
    monitor_ = std::make_unique<SimDetector>(
        twin_config(rig_.monitor->instrument, rig_, sim, "MON0001"), clock_, monitor_faults_,
        [this, ratio] { return ratio * optics_->source_power(clock_.now()); }, nullptr,
        options_.seed * 7919 + 2);
    monitor_io_ = start_instrument(*monitor_, rig_.monitor->instrument);
    served_.monitor->instrument.endpoint = served_endpoint(rig_.monitor->instrument, monitor_io_);
  }
}

// The endpoint the rig's transport reaches: the pty for serial, the port for tcp. A USBTMC
// detector is simulated in the tests under umockdev, so its VID:PID stays as written.
std::string RigSim::served_endpoint(const protocol::DetectorConfig& config, const Instrument& io) {
  switch (config.transport) {
    case protocol::DetectorTransport::serial: return io.pty_path;
    case protocol::DetectorTransport::tcp: return io.tcp_endpoint;
    case protocol::DetectorTransport::usbtmc: break;
  }
  return config.endpoint;
}

RigSim::Instrument RigSim::start_instrument(SimDetector& detector, const protocol::DetectorConfig& config) {
  Instrument io;
  // Served on TCP and on a pty whatever the rig names, so every driver transport can reach it.
  std::string host = "127.0.0.1";
  int port = 0;
  if (config.transport == protocol::DetectorTransport::tcp) {
    const protocol::HostPort at = protocol::split_host_port(config.endpoint);
    host = at.host;
    port = at.port;
  }
  io.tcp = std::make_unique<DetectorTcpServer>(detector);
  io.tcp_endpoint = host + ":" + std::to_string(io.tcp->start(host, port));
  io.pty = std::make_unique<DetectorPtyServer>(detector);
  const bool link = config.transport == protocol::DetectorTransport::serial && can_link(config.endpoint);
  io.pty_path = io.pty->start(link ? config.endpoint : "");
  if (link) io.pty_path = config.endpoint;  // the stable name, kept pointing at the live pty
  return io;
}

RigSim::~RigSim() { stop(); }

void RigSim::stop() {
  if (stopped_) return;
  stopped_ = true;
  for (Instrument* io : {&monitor_io_, &detector_io_}) {
    if (io->pty) io->pty->stop();
    if (io->tcp) io->tcp->stop();
  }
  if (modbus_) {
    stopped_stats_ = modbus_->stats();  // the listeners take their counters with them
    modbus_->stop();
  }
}

analysis::AxisAngles RigSim::angles() const {
  analysis::AxisAngles angles;
  for (std::size_t i = 0; i < rig_.axes.size(); ++i) {
    const double physical = axes_[i]->state().load * kDegree;
    switch (rig_.axes[i].role) {
      case protocol::AxisRole::sample_rotation: angles.sample = physical; break;
      case protocol::AxisRole::detector_arm: angles.detector = physical; break;
      case protocol::AxisRole::detector_elevation: angles.detector_elevation = physical; break;
      case protocol::AxisRole::sample_azimuth: angles.sample_azimuth = physical; break;
    }
  }
  return angles;
}

double RigSim::true_current() const { return optics_->photocurrent(angles(), clock_.now()); }

SimAxis* RigSim::axis(protocol::AxisRole role) const {
  for (std::size_t i = 0; i < rig_.axes.size(); ++i)
    if (rig_.axes[i].role == role) return axes_[i].get();
  return nullptr;
}

nlohmann::json RigSim::ready_json() const {
  nlohmann::json j;
  j["ready"] = true;
  j["modbus_tcp"] = modbus_tcp_;
  j["modbus_rtu"] = modbus_rtu_;
  j["detector"] = {{"tcp", detector_io_.tcp_endpoint}, {"pty", detector_io_.pty_path},
                   {"identity", detector_->config().identity}};
  if (monitor_)
    j["monitor"] = {{"tcp", monitor_io_.tcp_endpoint}, {"pty", monitor_io_.pty_path},
                    {"identity", monitor_->config().identity}, {"ratio", rig_.monitor->ratio}};
  j["sample"] = {{"model", to_string(model_)}, {"alpha", alpha_}, {"eta", eta()},
                 {"lit_from", protocol::to_string(lit_from_)}, {"truth", optics_->truth().report()}};
  j["source_power"] = optics_->config().source_power;
  j["time_scale"] = clock_.time_scale();
  // So that a test can read the rig clock while it runs (VirtualClock::start).
  j["clock_start_ns"] =
      std::chrono::duration_cast<std::chrono::nanoseconds>(clock_.start().time_since_epoch()).count();
  j["seed"] = options_.seed;
  j["pid"] = static_cast<long>(::getpid());
  return j;
}

nlohmann::json RigSim::final_json() const {
  const ModbusServerStats stats = stopped_ ? stopped_stats_ : modbus_->stats();
  nlohmann::json j;
  j["stopped"] = true;
  j["rig_time"] = clock_.now();
  j["modbus"] = {{"requests", stats.requests}, {"replies", stats.replies}, {"exceptions", stats.exceptions},
                 {"faults", stats.faults}, {"connections", stats.connections}};
  j["detector_queries"] = detector_->queries();
  j["detector_last_reply"] = detector_->last_reply_rig_time();
  // Readings taken while the amplifier still settled from a range change, and the auto-range
  // switches (each makes one such reading, which the driver discards): more readings than
  // switches means a driver that did not wait out a settle.
  j["detector_auto_range_changes"] = detector_->auto_range_changes();
  j["detector_reads_during_settle"] = detector_->reads_during_settle();
  j["truth"] = optics_->truth().report();
  // The meters' own events: zero corrections acquired (Keithley) and power cycles (a fault).
  j["detector_zero_acquisitions"] = detector_->zero_acquisitions();
  j["detector_power_cycles"] = detector_->power_cycles();
  if (!faults_.faults().empty()) j["fault_script"] = {{"events", faults_.event_counts()}, {"fired", faults_.fired()}};
  if (monitor_) {
    j["monitor_queries"] = monitor_->queries();
    j["monitor_auto_range_changes"] = monitor_->auto_range_changes();
    j["monitor_reads_during_settle"] = monitor_->reads_during_settle();
  }
  return j;
}

}  // namespace gonio::sim
