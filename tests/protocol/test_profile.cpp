// Controller profile files (protocol/profile_file.hpp): every built-in profile parses and serves
// its family, and a wrong profile is refused at FILE:LINE with what to change.
#include "gonio/protocol/profile_file.hpp"

#include <gtest/gtest.h>

#include <string>

#include "gonio/profile/families.hpp"

namespace gp = gonio::protocol;
namespace gpr = gonio::profile;

namespace {

const char* kSmallest = R"(
[profile]
name = "acme"
family = "gonio-default"
word_order = "high_first"
max_registers = 125
[registers]
control = 0
status = 1
target = { address = 2, words = 2 }
position = { address = 4, words = 2 }
speed = { address = 6, words = 2 }
acceleration = { address = 8, words = 2 }
home_offset = { address = 10, words = 2 }
window = 12
fault_code = 13
move_count = 14
ident = { address = 100, words = 4 }
firmware = 104
[commands]
move = 1
home = 2
stop = 3
clear_faults = 4
emergency_stop = 5
[status_bits]
moving = 0
in_position = 1
homed = 2
stall = 3
following_error = 4
limit_low = 5
limit_high = 6
home_switch = 7
fault_latched = 8
rebooted = 9
[fault_codes]
stall = 1
following_error = 2
limit_low = 3
limit_high = 4
rebooted = 5
[exceptions]
illegal_function = 1
illegal_address = 2
illegal_value = 3
busy = 6
[settings]
model = "ACME-1"
)";

std::string refusal(const std::string& text) {
  try {
    gp::parse_profile(text, "acme.toml");
  } catch (const gp::ProfileError& error) {
    return error.what();
  }
  ADD_FAILURE() << "the profile was accepted";
  return "";
}

std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

}  // namespace

TEST(ProfileFile, EveryBuiltInProfileParsesAndServesItsFamily) {
  const auto names = gp::builtin_profile_names();
  for (const char* wanted : {"gonio-default", "applied-motion", "applied-motion-mdx"})
    EXPECT_NE(std::find(names.begin(), names.end(), wanted), names.end()) << wanted;
  for (const std::string& name : names) {
    const auto p = gp::builtin_profile(name);
    ASSERT_TRUE(p) << name;
    EXPECT_FALSE(gpr::check_profile(*p)) << name << ": " << gpr::check_profile(*p)->what;
    EXPECT_NE(p->source.find("built-in profiles/"), std::string::npos) << p->source;
  }
  EXPECT_FALSE(gp::builtin_profile("acme"));
}

TEST(ProfileFile, AppliedMotionHasTheManualsMap) {
  // real-devices.md section 1, written here: 40001 alarm, 40002 status, 40007-08 position,
  // 40028-30 AC, DE, VE, 40031-32 DI, 40125 opcode; FP 0x67, SK 0xE1, SKD 0xE2; 50 registers.
  const auto p = *gp::builtin_profile("applied-motion");
  const auto m = std::get<gpr::AppliedMotionMap>(gpr::applied_motion_map(p));
  EXPECT_EQ(m.alarm.address, 0);
  EXPECT_EQ(m.status.address, 1);
  EXPECT_EQ(m.position.address, 6);
  EXPECT_EQ(m.accel.address, 27);
  EXPECT_EQ(m.decel.address, 28);
  EXPECT_EQ(m.velocity.address, 29);
  EXPECT_EQ(m.distance.address, 30);
  EXPECT_EQ(m.opcode, 124);
  EXPECT_EQ(m.op.fp, 0x67);
  EXPECT_EQ(m.op.fl, 0x66);
  EXPECT_EQ(m.op.sk, 0xE1);
  EXPECT_EQ(m.op.skd, 0xE2);
  EXPECT_EQ(m.op.sh, 0x6E);
  EXPECT_EQ(m.op.me, 0x9F);
  EXPECT_EQ(m.op.ax, 0xBA);
  EXPECT_EQ(m.bit.enabled, 1u << 0);
  EXPECT_EQ(m.bit.in_position, 1u << 3);
  EXPECT_EQ(m.bit.moving, 1u << 4);
  EXPECT_EQ(m.alarm_mask("cw_limit"), 1u << 2);
  EXPECT_EQ(m.alarm_mask("over_current"), 1u << 7);
  EXPECT_EQ(m.max_registers, 50);
  EXPECT_EQ(m.velocity_units_per_rev, 240);
  EXPECT_EQ(m.accel_units_per_rev, 6);
  EXPECT_EQ(m.poll_block().start, 0);
  EXPECT_EQ(m.poll_block().count, 8);  // alarm, status and position in one read
}

TEST(ProfileFile, TheSmallestProfileParses) {
  const auto p = gp::parse_profile(kSmallest, "acme.toml");
  EXPECT_EQ(p.name, "acme");
  EXPECT_EQ(p.text("model"), "ACME-1");
  EXPECT_EQ(p.source, "acme.toml");
}

TEST(ProfileFile, AWrongProfileIsRefusedWithItsPlace) {
  std::string r = refusal(replaced(kSmallest, "family = \"gonio-default\"", "family = \"gonio-defualt\""));
  EXPECT_NE(r.find("acme.toml:4:"), std::string::npos) << r;
  EXPECT_NE(r.find("did you mean \"gonio-default\""), std::string::npos) << r;
  r = refusal(replaced(kSmallest, "window = 12\n", ""));
  EXPECT_NE(r.find("no register 'window'"), std::string::npos) << r;
  EXPECT_NE(r.find("add window = ADDRESS to [registers]"), std::string::npos) << r;
  r = refusal(replaced(kSmallest, "position = { address = 4, words = 2 }", "position = 4"));
  EXPECT_NE(r.find("register 'position' has 1 word(s)"), std::string::npos) << r;
  r = refusal(replaced(kSmallest, "rebooted = 9", "rebooted = 16"));
  EXPECT_NE(r.find("does not fit the 16-bit word"), std::string::npos) << r;
  r = refusal(replaced(kSmallest, "position = { address = 4, words = 2 }", "position = { address = 400, words = 2 }"));
  EXPECT_NE(r.find("more than one request may read"), std::string::npos) << r;
}
