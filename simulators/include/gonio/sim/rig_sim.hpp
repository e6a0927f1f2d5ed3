// The whole simulated rig composed from a rig file: one SimAxis per [[axis]], the twin of the
// family its profile names, behind Modbus servers (one TCP server per distinct host:port with a
// unit id per axis; one pty per RTU line, its axes the slaves on it), the
// detector (TCP and pty) whose photocurrent is the ground truth of optics.hpp, and the beam monitor
// when the rig file has [monitor]. Built in dependency order (clock, faults, log, axes, servers,
// optics, detectors) and torn down in reverse (design.md example 8). gonio-sim is a thin main()
// around this class; tests build it in-process too.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/analysis/geometry.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/clock.hpp"
#include "gonio/sim/command_log.hpp"
#include "gonio/sim/detector.hpp"
#include "gonio/sim/faults.hpp"
#include "gonio/sim/modbus_server.hpp"
#include "gonio/sim/optics.hpp"
#include "gonio/sim/sim_config.hpp"

namespace gonio::sim {

// The twin of one instrument of the rig ([detector] or [monitor]) as gonio-sim builds it: its
// model's profile (the one goniod's driver reads) for the identity (the real *IDN? with `serial`
// as its serial number), range table, terminator and limits; [simulator] for the input's noise,
// in the instrument's unit; [sample] wavelength for a power meter's light. Throws
// std::invalid_argument for a model without a twin.
SimDetectorConfig twin_config(const protocol::DetectorConfig& detector, const protocol::Rig& rig,
                              const SimulatorConfig& sim, const std::string& serial);

struct RigSimOptions {
  // The rig file's [simulator] table (load_simulator_config); the defaults when not given.
  SimulatorConfig simulator;
  // The simulated sample; unset values come from `simulator` (then [sample] for eta).
  std::optional<SampleModel> model;
  std::optional<double> alpha;
  std::optional<double> eta;
  std::optional<protocol::LitFrom> lit_from;
  double time_scale = 1.0;
  std::string faults_path;       // empty: no scripted faults
  std::uint64_t seed = 1;
  std::string command_log_path;  // empty: no log
  double aperture_tolerance = 1e-4;
  TruthOptions truth;  // beyond the single-scattering model (truth.hpp); its seed is `seed`
};

class RigSim {
 public:
  // Builds and starts serving at once. Throws std::runtime_error (std::invalid_argument for a
  // rig or fault script the simulator cannot serve, e.g. an axis.alarm no axis's profile has)
  // naming what failed.
  RigSim(protocol::Rig rig, RigSimOptions options);
  ~RigSim();  // stop()
  RigSim(const RigSim&) = delete;
  RigSim& operator=(const RigSim&) = delete;

  void stop();  // idempotent

  // {"ready":true,"modbus_tcp":[...],"modbus_rtu":[...],"detector":{"tcp":..,"pty":..},...}
  nlohmann::json ready_json() const;
  // {"stopped":true,"rig_time":...,"modbus":{...},"detector_queries":...}
  nlohmann::json final_json() const;
  // The rig file with the endpoints actually served (ports picked, ptys created); its [simulator]
  // table is simulator() (--write-rig writes both: protocol::to_toml has no [simulator]).
  const protocol::Rig& served_rig() const { return served_; }
  const SimulatorConfig& simulator() const { return options_.simulator; }

  double rig_time() const { return clock_.now(); }
  const VirtualClock& clock() const { return clock_; }
  const Optics& optics() const { return *optics_; }
  // Physical axis angles now (the load, noise-free), radians.
  analysis::AxisAngles angles() const;
  // The detector's noiseless photocurrent now.
  double true_current() const;
  SimAxis* axis(protocol::AxisRole role) const;
  SimDetector& detector() { return *detector_; }
  const protocol::Rig& rig() const { return rig_; }
  SampleModel model() const { return model_; }
  double alpha() const { return alpha_; }
  double eta() const { return optics_->config().sample_index; }
  protocol::LitFrom lit_from() const { return lit_from_; }

 private:
  struct Instrument {
    std::unique_ptr<DetectorTcpServer> tcp;
    std::unique_ptr<DetectorPtyServer> pty;
    std::string tcp_endpoint, pty_path;
  };
  Instrument start_instrument(SimDetector& detector, const protocol::DetectorConfig& config);
  static std::string served_endpoint(const protocol::DetectorConfig& config, const Instrument& io);

  protocol::Rig rig_;
  protocol::Rig served_;
  RigSimOptions options_;
  SampleModel model_ = SampleModel::ggx;
  double alpha_ = 0.0;
  protocol::LitFrom lit_from_ = protocol::LitFrom::air;
  VirtualClock clock_;
  FaultScript faults_;
  FaultScript monitor_faults_;  // none: the script's detector faults count the detector's queries
  std::unique_ptr<CommandLog> log_;
  std::vector<std::unique_ptr<SimAxis>> axes_;  // in rig order
  std::unique_ptr<ModbusServer> modbus_;
  std::unique_ptr<Optics> optics_;
  std::unique_ptr<SimDetector> detector_;
  std::unique_ptr<SimDetector> monitor_;
  Instrument detector_io_, monitor_io_;
  nlohmann::json modbus_tcp_, modbus_rtu_;
  bool stopped_ = false;
  ModbusServerStats stopped_stats_;
};

}  // namespace gonio::sim
