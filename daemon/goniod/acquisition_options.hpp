// How point acquisition polls and how long it waits (acquisition.hpp). A header of its own, with no
// dependencies, so the end-to-end tests read the defaults goniod runs with instead of copying them.
#pragma once

namespace gonio::goniod {

struct AcquisitionOptions {
  double poll_interval = 0.01;  // rig seconds between axis polls near a leg's predicted end
  // Rig seconds between polls while every moving axis is predicted to be mid-leg: a stall or a
  // limit trip is seen within this; the emergency stop does not wait for a poll.
  double supervise_interval = 0.1;
  double move_timeout = 120.0;  // rig seconds a single move may take before it counts as stalled
  double home_timeout = 300.0;  // rig seconds for homing every axis
};

}  // namespace gonio::goniod
