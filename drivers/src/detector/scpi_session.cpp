// The SCPI conversation every meter dialect shares (scpi_session.hpp).
#include "scpi_session.hpp"

#include "scpi_text.hpp"

namespace gonio::drivers::detail {

void ScpiSession::note(const DeviceError& error) {
  // After a lost link the device may have been power-cycled: identify and re-apply settings.
  if (error.kind == ErrorKind::disconnected || (lose_on_timeout_ && error.kind == ErrorKind::timeout)) lost_ = true;
}

Status ScpiSession::send(const std::string& command) {
  Status sent = transport_->write_line(command);
  if (!sent) note(sent.error());
  return sent;
}

Result<std::string> ScpiSession::query(const std::string& command, double timeout_seconds) {
  if (Status sent = send(command); !sent) return sent.error();
  Result<std::string> reply = transport_->read_line(timeout_seconds);
  if (!reply) {
    DeviceError error = reply.error();
    note(error);
    // A late or partial reply would be taken for the answer to the next query: drop it.
    if (error.kind == ErrorKind::timeout || error.kind == ErrorKind::protocol) (void)transport_->clear();
    error.message = command + " on " + transport_->describe() + ": " + error.message;
    return error;
  }
  for (const char c : *reply) {
    const auto byte = static_cast<unsigned char>(c);
    if (byte < 0x20 && c != '\t') {
      (void)transport_->clear();
      return bad_reply(*reply, "control byte in reply to " + command);
    }
  }
  return reply;
}

Status ScpiSession::check_errors(const std::string& error_query, const std::string& after, double timeout_seconds) {
  Result<std::string> reply = query(error_query, timeout_seconds);
  if (!reply) return reply.error();
  // "0,"No error"" (SCPI), "+0,..." (some meters sign it).
  const std::string_view text = *reply;
  if (text == "0" || text.rfind("0,", 0) == 0 || text.rfind("+0,", 0) == 0) return ok_status();
  return make_error(ErrorKind::exception, false, "detector on " + describe() + " refused " + after + ": " + *reply);
}

}  // namespace gonio::drivers::detail
