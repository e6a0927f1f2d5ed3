// USBTMC transport on libusb. Every libusb error is translated once, here, keeping its code,
// libusb_error_name and libusb_strerror text. Message layout: USBTMC 1.0, section 3.
#include "gonio/drivers/usbtmc_transport.hpp"

#include <libusb.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <thread>
#include <vector>

namespace gonio::drivers {
namespace {

constexpr std::uint8_t msg_dev_dep_out = 1;          // DEV_DEP_MSG_OUT
constexpr std::uint8_t msg_request_dev_dep_in = 2;   // REQUEST_DEV_DEP_MSG_IN / DEV_DEP_MSG_IN
constexpr std::uint8_t usbtmc_class = 0xfe, usbtmc_subclass = 0x03;
constexpr std::size_t header_size = 12;
// Class requests (USBTMC 1.0 table 15) and status values (table 16).
constexpr std::uint8_t initiate_abort_bulk_out = 1, check_abort_bulk_out_status = 2,
                       initiate_abort_bulk_in = 3, check_abort_bulk_in_status = 4,
                       initiate_clear = 5, check_clear_status = 6;
constexpr std::uint8_t status_success = 0x01, status_pending = 0x02;
constexpr int max_status_polls = 50;  // a device still pending after this is treated as failed

void put_u32(unsigned char* at, std::uint32_t value) {
  for (int i = 0; i < 4; ++i) at[i] = static_cast<unsigned char>(value >> (8 * i));
}
std::uint32_t get_u32(const unsigned char* at) {
  std::uint32_t value = 0;
  for (int i = 3; i >= 0; --i) value = (value << 8) | at[i];
  return value;
}

unsigned timeout_ms(double seconds) {
  // libusb treats 0 as "wait forever": never pass it.
  return static_cast<unsigned>(std::max(1.0, seconds * 1000.0));
}

DeviceError plain_error(ErrorKind kind, bool retryable, std::string message) {
  DeviceError error;
  error.kind = kind;
  error.retryable = retryable;
  error.message = std::move(message);
  return error;
}

bool parse_hex16(const std::string& text, std::uint16_t& out) {
  if (text.empty() || text.size() > 4 ||
      text.find_first_not_of("0123456789abcdefABCDEF") != std::string::npos)
    return false;
  out = static_cast<std::uint16_t>(std::stoul(text, nullptr, 16));
  return true;
}

}  // namespace

Result<UsbtmcTransportOptions> parse_usbtmc_endpoint(const std::string& endpoint) {
  UsbtmcTransportOptions options;
  const auto first = endpoint.find(':');
  const auto second = first == std::string::npos ? first : endpoint.find(':', first + 1);
  const std::string vid = endpoint.substr(0, first);
  const std::string pid = first == std::string::npos
                              ? ""
                              : endpoint.substr(first + 1, second == std::string::npos
                                                               ? std::string::npos
                                                               : second - first - 1);
  if (!parse_hex16(vid, options.vendor_id) || !parse_hex16(pid, options.product_id))
    return plain_error(ErrorKind::invalid_argument, false,
                       "usbtmc endpoint \"" + endpoint +
                           "\" is not VID:PID[:serial] in hex (e.g. 1209:0001:SIM0001)");
  if (second != std::string::npos) {
    options.serial = endpoint.substr(second + 1);
    if (options.serial.empty())
      return plain_error(ErrorKind::invalid_argument, false,
                         "usbtmc endpoint \"" + endpoint + "\": empty serial number");
  }
  return options;
}

UsbtmcTransport::UsbtmcTransport(UsbtmcTransportOptions options) : options_(std::move(options)) {}

UsbtmcTransport::~UsbtmcTransport() {
  close();
  if (context_ != nullptr) libusb_exit(context_);
}

std::string UsbtmcTransport::describe() const {
  char text[32];
  std::snprintf(text, sizeof text, "usbtmc %04x:%04x", options_.vendor_id, options_.product_id);
  return std::string(text) + (options_.serial.empty() ? "" : ":" + options_.serial);
}

DeviceError UsbtmcTransport::failed(int code, const char* what) {
  DeviceError error;
  error.native_code = code;
  error.native_text = std::string(libusb_error_name(code)) + ": " + libusb_strerror(code);
  error.message = describe() + ": " + what;
  switch (code) {
    case LIBUSB_ERROR_TIMEOUT:
      error.kind = ErrorKind::timeout;
      error.retryable = true;
      break;
    case LIBUSB_ERROR_NO_DEVICE:
    case LIBUSB_ERROR_NOT_FOUND:
      error.kind = ErrorKind::disconnected;
      error.retryable = true;
      error.message += "; the device went away, the next command reopens it";
      close();
      break;
    case LIBUSB_ERROR_PIPE:
    case LIBUSB_ERROR_OVERFLOW:
      error.kind = ErrorKind::protocol;
      error.retryable = true;
      break;
    case LIBUSB_ERROR_ACCESS:
      error.kind = ErrorKind::io;
      error.message += "; no permission on the USB device node (udev rule for the VID:PID?)";
      break;
    case LIBUSB_ERROR_BUSY:
      error.kind = ErrorKind::io;
      error.message += "; the interface is claimed by another program or the kernel usbtmc driver";
      break;
    case LIBUSB_ERROR_IO:
    case LIBUSB_ERROR_INTERRUPTED:
      error.kind = ErrorKind::io;
      error.retryable = true;
      break;
    default:
      error.kind = ErrorKind::io;
      break;
  }
  return error;
}

void UsbtmcTransport::close() {
  if (handle_ != nullptr) {
    if (interface_ >= 0) libusb_release_interface(handle_, interface_);
    libusb_close(handle_);
  }
  handle_ = nullptr;
  interface_ = -1;
  pending_.clear();
}

Status UsbtmcTransport::open() {
  close();
  if (context_ == nullptr) {
    if (const int rc = libusb_init(&context_); rc != 0) {
      context_ = nullptr;
      return failed(rc, "libusb_init failed");
    }
  }
  libusb_device** list = nullptr;
  const ssize_t count = libusb_get_device_list(context_, &list);
  if (count < 0) return failed(static_cast<int>(count), "cannot list USB devices");
  DeviceError last = plain_error(ErrorKind::disconnected, true,
                                 describe() + ": no such USB device; is it plugged in?");
  for (ssize_t i = 0; i < count && handle_ == nullptr; ++i) {
    libusb_device_descriptor device{};
    if (libusb_get_device_descriptor(list[i], &device) != 0) continue;
    if (device.idVendor != options_.vendor_id || device.idProduct != options_.product_id) continue;
    libusb_device_handle* handle = nullptr;
    if (const int rc = libusb_open(list[i], &handle); rc != 0) {
      last = failed(rc, "cannot open the USB device");
      continue;
    }
    if (!options_.serial.empty()) {
      unsigned char serial[128] = {};
      const int n = device.iSerialNumber == 0
                        ? 0
                        : libusb_get_string_descriptor_ascii(handle, device.iSerialNumber, serial,
                                                             sizeof serial - 1);
      if (n < 0 || options_.serial != reinterpret_cast<const char*>(serial)) {
        libusb_close(handle);
        continue;
      }
    }
    // The USBTMC interface and its bulk endpoints, from the active configuration.
    libusb_config_descriptor* config = nullptr;
    if (const int rc = libusb_get_active_config_descriptor(list[i], &config); rc != 0) {
      last = failed(rc, "cannot read the configuration descriptor");
      libusb_close(handle);
      continue;
    }
    int found = -1;
    unsigned char out = 0, in = 0;
    for (int k = 0; k < config->bNumInterfaces && found < 0; ++k) {
      const libusb_interface& interface = config->interface[k];
      for (int a = 0; a < interface.num_altsetting && found < 0; ++a) {
        const libusb_interface_descriptor& alt = interface.altsetting[a];
        if (alt.bInterfaceClass != usbtmc_class || alt.bInterfaceSubClass != usbtmc_subclass)
          continue;
        out = in = 0;
        for (int e = 0; e < alt.bNumEndpoints; ++e) {
          const libusb_endpoint_descriptor& endpoint = alt.endpoint[e];
          if ((endpoint.bmAttributes & LIBUSB_TRANSFER_TYPE_MASK) != LIBUSB_TRANSFER_TYPE_BULK)
            continue;
          if (endpoint.bEndpointAddress & LIBUSB_ENDPOINT_IN) in = endpoint.bEndpointAddress;
          else out = endpoint.bEndpointAddress;
        }
        if (in != 0 && out != 0) found = alt.bInterfaceNumber;
      }
    }
    libusb_free_config_descriptor(config);
    if (found < 0) {
      last = plain_error(ErrorKind::protocol, false,
                         describe() + ": the device has no USBTMC interface with bulk endpoints");
      libusb_close(handle);
      continue;
    }
    libusb_set_auto_detach_kernel_driver(handle, 1);  // the kernel usbtmc driver may hold it
    if (const int rc = libusb_claim_interface(handle, found); rc != 0) {
      last = failed(rc, "cannot claim the USBTMC interface");
      libusb_close(handle);
      continue;
    }
    handle_ = handle;
    interface_ = found;
    out_endpoint_ = out;
    in_endpoint_ = in;
  }
  libusb_free_device_list(list, 1);
  if (handle_ == nullptr) return last;
  return ok_status();
}

std::uint8_t UsbtmcTransport::next_tag() {
  tag_ = static_cast<std::uint8_t>(tag_ % 255 + 1);  // 1..255: bTag 0 is not allowed
  return tag_;
}

Result<int> UsbtmcTransport::control_in(std::uint8_t request, std::uint16_t value,
                                        std::uint16_t index, unsigned char* data,
                                        std::uint16_t length, bool to_endpoint) {
  const auto type = static_cast<std::uint8_t>(
      unsigned{LIBUSB_ENDPOINT_IN} | unsigned{LIBUSB_REQUEST_TYPE_CLASS} |
      (to_endpoint ? unsigned{LIBUSB_RECIPIENT_ENDPOINT} : unsigned{LIBUSB_RECIPIENT_INTERFACE}));
  const int rc = libusb_control_transfer(handle_, type, request, value, index, data, length,
                                         timeout_ms(options_.io_timeout));
  if (rc < 0) return failed(rc, "USBTMC control request failed");
  return rc;
}

void UsbtmcTransport::abort_bulk_out(std::uint8_t tag) {
  // Best effort (USBTMC 1.0 section 4.2.1.2): the caller reports the original error.
  if (handle_ == nullptr) return;
  unsigned char reply[8] = {};
  auto started = control_in(initiate_abort_bulk_out, tag, out_endpoint_, reply, 2, true);
  if (started.ok() && *started >= 1 && reply[0] == status_success) {
    for (int i = 0; i < max_status_polls && handle_ != nullptr; ++i) {
      auto status = control_in(check_abort_bulk_out_status, 0, out_endpoint_, reply, 8, true);
      if (!status.ok() || *status < 1 || reply[0] != status_pending) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  if (handle_ != nullptr) libusb_clear_halt(handle_, out_endpoint_);
}

void UsbtmcTransport::abort_bulk_in(std::uint8_t tag) {
  // USBTMC 1.0 section 4.2.1.4: abort, drain the bulk-IN FIFO, poll until done.
  if (handle_ == nullptr) return;
  unsigned char reply[8] = {};
  auto started = control_in(initiate_abort_bulk_in, tag, in_endpoint_, reply, 2, true);
  if (!started.ok() || *started < 1 || reply[0] != status_success) return;
  for (int i = 0; i < max_status_polls && handle_ != nullptr; ++i) {
    auto status = control_in(check_abort_bulk_in_status, 0, in_endpoint_, reply, 8, true);
    if (!status.ok() || *status < 1 || reply[0] != status_pending) break;
    if (reply[1] & 1) {  // bmAbortBulkIn.D0: the FIFO still holds data, read it away
      unsigned char drain[512];
      int got = 0;
      libusb_bulk_transfer(handle_, in_endpoint_, drain, sizeof drain, &got, 10);
    } else {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
}

Status UsbtmcTransport::write_line(const std::string& line) {
  if (handle_ == nullptr) {
    if (Status s = open(); !s) return s;
  }
  const std::string payload = line + "\n";
  const std::uint8_t tag = next_tag();
  std::vector<unsigned char> message(header_size + ((payload.size() + 3) & ~std::size_t{3}), 0);
  message[0] = msg_dev_dep_out;
  message[1] = tag;
  message[2] = static_cast<unsigned char>(~tag);
  put_u32(&message[4], static_cast<std::uint32_t>(payload.size()));
  message[8] = 0x01;  // bmTransferAttributes.EOM: the command is complete in this transfer
  std::memcpy(&message[header_size], payload.data(), payload.size());
  int sent = 0;
  const int rc = libusb_bulk_transfer(handle_, out_endpoint_, message.data(),
                                      static_cast<int>(message.size()), &sent,
                                      timeout_ms(options_.io_timeout));
  if (rc != 0) {
    DeviceError error = failed(rc, "bulk-OUT of a command failed");
    abort_bulk_out(tag);
    return error;
  }
  if (sent != static_cast<int>(message.size())) {
    abort_bulk_out(tag);
    return plain_error(ErrorKind::timeout, true, describe() + ": bulk-OUT sent " +
                                                     std::to_string(sent) + " of " +
                                                     std::to_string(message.size()) + " bytes");
  }
  return ok_status();
}

Result<std::string> UsbtmcTransport::read_line(double timeout_seconds) {
  if (handle_ == nullptr)
    return plain_error(ErrorKind::disconnected, true, describe() + ": not open");
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_seconds));
  while (true) {
    if (const auto end = pending_.find('\n'); end != std::string::npos) {
      std::string line = pending_.substr(0, end);
      pending_.erase(0, end + 1);
      if (!line.empty() && line.back() == '\r') line.pop_back();
      return line;
    }
    const double left = std::chrono::duration<double>(deadline - std::chrono::steady_clock::now())
                            .count();
    if (left <= 0) {
      DeviceError error = plain_error(ErrorKind::timeout, true,
                                      describe() + ": no complete reply line in " +
                                          std::to_string(timeout_seconds) + " s");
      if (!pending_.empty()) error.message += " (truncated reply: message without terminator)";
      return error;
    }
    const std::uint8_t tag = next_tag();
    unsigned char request[header_size] = {};
    request[0] = msg_request_dev_dep_in;
    request[1] = tag;
    request[2] = static_cast<unsigned char>(~tag);
    put_u32(&request[4], options_.max_transfer);
    int sent = 0;
    if (const int rc = libusb_bulk_transfer(handle_, out_endpoint_, request, header_size, &sent,
                                            timeout_ms(options_.io_timeout));
        rc != 0) {
      DeviceError error = failed(rc, "bulk-OUT of REQUEST_DEV_DEP_MSG_IN failed");
      abort_bulk_out(tag);
      return error;
    }
    std::vector<unsigned char> reply((header_size + options_.max_transfer + 511) & ~std::size_t{511});
    int got = 0;
    if (const int rc = libusb_bulk_transfer(handle_, in_endpoint_, reply.data(),
                                            static_cast<int>(reply.size()), &got,
                                            timeout_ms(left));
        rc != 0) {
      DeviceError error = failed(rc, "bulk-IN of the reply failed");
      if (error.kind == ErrorKind::timeout && !pending_.empty())
        error.message += " (truncated reply: message without terminator)";
      abort_bulk_in(tag);
      return error;
    }
    // Header check (USBTMC 1.0 table 9): MsgID, bTag echoed with its inverse, TransferSize fits.
    if (got < static_cast<int>(header_size) || reply[0] != msg_request_dev_dep_in ||
        reply[1] != tag || reply[2] != static_cast<unsigned char>(~tag)) {
      abort_bulk_in(tag);
      pending_.clear();
      return plain_error(ErrorKind::protocol, true,
                         describe() + ": bulk-IN header is not DEV_DEP_MSG_IN for bTag " +
                             std::to_string(tag));
    }
    const std::uint32_t size = get_u32(&reply[4]);
    if (size > static_cast<std::uint32_t>(got) - header_size || size > options_.max_transfer) {
      abort_bulk_in(tag);
      pending_.clear();
      return plain_error(ErrorKind::protocol, true,
                         describe() + ": bulk-IN TransferSize " + std::to_string(size) +
                             " exceeds the " + std::to_string(got - 12) + " bytes received");
    }
    pending_.append(reinterpret_cast<const char*>(&reply[header_size]), size);
    const bool end_of_message = reply[8] & 0x01;
    if (end_of_message && pending_.find('\n') == std::string::npos) {
      const std::size_t bytes = pending_.size();
      pending_.clear();
      return plain_error(ErrorKind::protocol, true,
                         describe() + ": reply message of " + std::to_string(bytes) +
                             " bytes ended without the line terminator (truncated reply)");
    }
  }
}

Status UsbtmcTransport::clear() {
  pending_.clear();
  if (handle_ == nullptr) return ok_status();
  // USBTMC 1.0 section 4.2.1.6: INITIATE_CLEAR, poll CHECK_CLEAR_STATUS, then clear the halt.
  unsigned char reply[2] = {};
  auto started = control_in(initiate_clear, 0, static_cast<std::uint16_t>(interface_), reply, 1,
                            false);
  if (!started) return started.error();
  if (*started < 1 || reply[0] != status_success)
    return plain_error(ErrorKind::protocol, true,
                       describe() + ": INITIATE_CLEAR answered status " + std::to_string(reply[0]));
  for (int i = 0;; ++i) {
    auto status = control_in(check_clear_status, 0, static_cast<std::uint16_t>(interface_), reply,
                             2, false);
    if (!status) return status.error();
    if (*status >= 1 && reply[0] == status_success) break;
    if (*status < 1 || reply[0] != status_pending || i >= max_status_polls)
      return plain_error(ErrorKind::protocol, true,
                         describe() + ": CHECK_CLEAR_STATUS answered status " +
                             std::to_string(reply[0]));
    if (reply[1] & 1) {  // bmClear.D0: bulk-IN FIFO holds data
      unsigned char drain[512];
      int got = 0;
      libusb_bulk_transfer(handle_, in_endpoint_, drain, sizeof drain, &got, 10);
    } else {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  if (const int rc = libusb_clear_halt(handle_, out_endpoint_); rc != 0)
    return failed(rc, "CLEAR_FEATURE(ENDPOINT_HALT) on bulk-OUT failed");
  return ok_status();
}

}  // namespace gonio::drivers
