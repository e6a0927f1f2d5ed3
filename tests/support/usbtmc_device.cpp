// The simulated USBTMC detector behind umockdev's usbfs ioctl emulation. libusb (Linux usbfs
// back-end) submits URBs with USBDEVFS_SUBMITURB, polls the device fd and collects finished ones
// with USBDEVFS_REAPURBNDELAY, and cancels with USBDEVFS_DISCARDURB; every call arrives here, on
// umockdev's handler thread, as a "handle-ioctl" signal. The test process shares the address
// space, but all client memory goes through umockdev_ioctl_data_resolve so it is synced back.
#include "usbtmc_device.hpp"

#include <linux/ioctl.h>
#include <linux/usbdevice_fs.h>
#include <umockdev.h>

#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <thread>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <mutex>
#include <stdexcept>

namespace gonio::test {
namespace {

constexpr std::size_t header_size = 12;
constexpr unsigned char bulk_out = 0x02, bulk_in = 0x81;

std::uint32_t get_u32(const unsigned char* at) {
  std::uint32_t value = 0;
  for (int i = 3; i >= 0; --i) value = (value << 8) | at[i];
  return value;
}
void put_u32(unsigned char* at, std::uint32_t value) {
  for (int i = 0; i < 4; ++i) at[i] = static_cast<unsigned char>(value >> (8 * i));
}

std::string hex(const std::vector<unsigned char>& bytes) {
  std::string out;
  char two[3];
  for (const unsigned char b : bytes) {
    std::snprintf(two, sizeof two, "%02x", b);
    out += two;
  }
  return out;
}

}  // namespace

bool in_umockdev() {
  // umockdev_in_mock_environment() of umockdev 0.17.16 answered false under umockdev-wrapper
  // here, so look for the preload library the wrapper puts in LD_PRELOAD.
  const char* preload = std::getenv("LD_PRELOAD");
  return umockdev_in_mock_environment() != 0 ||
         (preload != nullptr && std::strstr(preload, "libumockdev-preload") != nullptr);
}

struct UsbtmcSimDevice::Impl {
  sim::SimDetector& detector;
  UsbtmcDeviceOptions options;
  Counters counters;
  UMockdevTestbed* testbed = nullptr;
  UMockdevIoctlBase* handler = nullptr;
  std::atomic<int> devnum{1};  // the device address; a power cycle enumerates at the next one

  // Re-enumeration after a power cycle, on a thread of its own (umockdev's handler thread must not
  // wait for the testbed): leave the bus now, come back when the meter has booted.
  std::thread enumerator;
  std::mutex enumerator_mutex;
  std::condition_variable enumerator_wake;
  bool power_cycle_pending = false;
  std::chrono::steady_clock::time_point power_cycle_until{};
  bool stopping = false;

  // Handler-thread state (umockdev calls the handler from one thread; the mutex is for teardown).
  std::mutex mutex;
  struct Urb {
    UMockdevIoctlData* data;  // resolved struct usbdevfs_urb (its buffer resolved too)
  };
  std::deque<Urb> waiting_in;  // bulk-IN URBs waiting for a reply
  std::deque<Urb> done;        // finished, to be reaped
  std::string command;         // bytes of the DEV_DEP_MSG_OUT being assembled
  std::string reply;           // reply bytes the device holds for bulk-IN
  int request_tag = -1;        // the REQUEST_DEV_DEP_MSG_IN waiting to be answered
  std::uint32_t request_size = 0;
  int previous_tag = 0;
  std::atomic<bool> stall_out{false};
  std::chrono::steady_clock::time_point down_until{};

  Impl(sim::SimDetector& d, UsbtmcDeviceOptions o) : detector(d), options(std::move(o)) {}

  static usbdevfs_urb* urb_of(const Urb& urb) {
    return reinterpret_cast<usbdevfs_urb*>(urb.data->data);
  }

  void finish(Urb urb, int status, int actual_length) {
    usbdevfs_urb* u = urb_of(urb);
    u->status = status;
    u->actual_length = actual_length;
    done.push_back(urb);
  }

  bool down() const { return std::chrono::steady_clock::now() < down_until; }

  static std::string node_of(int number) {
    char text[40];
    std::snprintf(text, sizeof text, "/dev/bus/usb/001/%03d", number);
    return text;
  }
  std::string node() const { return node_of(devnum.load()); }

  std::string description(int number) const {
    // Device descriptor (USB 2.0, EP0 64 bytes, iSerialNumber 3, one configuration), then the
    // configuration: one interface of class 0xFE/0x03 (USBTMC), protocol 1 (USB488), two bulk
    // endpoints of 512 bytes.
    const std::vector<unsigned char> descriptors = {
        0x12, 0x01, 0x00, 0x02, 0x00, 0x00, 0x00, 0x40,
        static_cast<unsigned char>(options.vendor_id & 0xff), static_cast<unsigned char>(options.vendor_id >> 8),
        static_cast<unsigned char>(options.product_id & 0xff), static_cast<unsigned char>(options.product_id >> 8),
        0x00, 0x01, 0x00, 0x00, 0x03, 0x01,
        0x09, 0x02, 0x20, 0x00, 0x01, 0x01, 0x00, 0x80, 0x32,
        0x09, 0x04, 0x00, 0x00, 0x02, 0xfe, 0x03, 0x01, 0x00,
        0x07, 0x05, bulk_out, 0x02, 0x00, 0x02, 0x00,
        0x07, 0x05, bulk_in, 0x02, 0x00, 0x02, 0x00,
    };
    char ids[160];
    std::snprintf(ids, sizeof ids,
                  "E: DEVNUM=%03d\nE: DEVNAME=/dev/bus/usb/001/%03d\nA: devnum=%d\\n\nA: idVendor=%04x\\n\nA: idProduct=%04x\\n\n",
                  number, number, number, options.vendor_id, options.product_id);
    return "P: /devices/usb1\n"
           "N: bus/usb/001/" + node_of(number).substr(std::string("/dev/bus/usb/001/").size()) + "\n"
           "E: SUBSYSTEM=usb\n"
           "E: DRIVER=usb\n"
           "E: BUSNUM=001\n"
           "E: DEVTYPE=usb_device\n"
           "A: busnum=1\\n\n"
           "A: bConfigurationValue=1\\n\n"
           "A: speed=480\\n\n" +
           std::string(ids) + "A: serial=" + options.serial + "\\n\n" + "H: descriptors=" + hex(descriptors) + "\n";
  }

  // Adds the device at address `number` with its ioctl handler; throws when umockdev refuses.
  void enumerate(int number) {
    GError* error = nullptr;
    // Attach first, so the node is emulated before libusb can see the device.
    if (!umockdev_testbed_attach_ioctl(testbed, node_of(number).c_str(), handler, &error)) {
      const std::string text = error != nullptr ? error->message : "unknown error";
      g_clear_error(&error);
      throw std::runtime_error("umockdev: cannot attach the ioctl handler: " + text);
    }
    if (!umockdev_testbed_add_from_string(testbed, description(number).c_str(), &error)) {
      const std::string text = error != nullptr ? error->message : "unknown error";
      g_clear_error(&error);
      throw std::runtime_error("umockdev: cannot add the USBTMC device: " + text);
    }
  }

  void run_enumerator() {
    while (true) {
      std::chrono::steady_clock::time_point until;
      {
        std::unique_lock<std::mutex> lock(enumerator_mutex);
        enumerator_wake.wait(lock, [&] { return stopping || power_cycle_pending; });
        if (stopping) return;
        power_cycle_pending = false;
        until = power_cycle_until;
      }
      // Off the bus now (libusb hears the uevent), back at the next address after the boot time.
      umockdev_testbed_uevent(testbed, "/sys/devices/usb1", "remove");
      umockdev_testbed_remove_device(testbed, "/sys/devices/usb1");
      {
        std::unique_lock<std::mutex> lock(enumerator_mutex);
        if (enumerator_wake.wait_until(lock, until, [&] { return stopping; })) return;
      }
      const int next = devnum.load() + 1;
      try {
        enumerate(next);
      } catch (const std::exception&) {
        return;  // the test sees the device never come back
      }
      devnum = next;
      umockdev_testbed_uevent(testbed, "/sys/devices/usb1", "add");
      ++counters.enumerations;
    }
  }

  void check_tag(const unsigned char* header) {
    const int tag = header[1];
    const bool inverse_ok = header[2] == static_cast<unsigned char>(~header[1]);
    if (tag == 0 || !inverse_ok || (previous_tag != 0 && tag != previous_tag % 255 + 1))
      ++counters.bad_tags;
    previous_tag = tag;
    counters.last_tag = tag;
  }

  // One command line into the simulated instrument; its reply is held for bulk-IN.
  void run_command(const std::string& line) {
    const sim::SimReply answer = detector.respond(line);
    switch (answer.action) {
      case sim::SimReply::Action::none: break;
      case sim::SimReply::Action::send: reply += answer.text + "\n"; break;
      case sim::SimReply::Action::send_truncated: reply += answer.text; break;
      case sim::SimReply::Action::power_cycle:
      case sim::SimReply::Action::disconnect: {
        // The instrument drops off the bus: everything in flight fails, new URBs get ENODEV.
        const double wall = answer.down_seconds / detector.clock().time_scale();
        down_until = std::chrono::steady_clock::now() +
                     std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                         std::chrono::duration<double>(wall));
        for (Urb& urb : waiting_in) finish(urb, -ENODEV, 0);
        waiting_in.clear();
        reply.clear();
        command.clear();
        request_tag = -1;
        previous_tag = 0;  // a new session after the device comes back
        if (answer.action == sim::SimReply::Action::power_cycle) {
          std::lock_guard<std::mutex> lock(enumerator_mutex);
          power_cycle_pending = true;
          power_cycle_until = down_until;
          enumerator_wake.notify_all();
        }
        break;
      }
    }
  }

  void answer_bulk_in() {
    while (!waiting_in.empty() && request_tag >= 0 && !reply.empty()) {
      Urb urb = waiting_in.front();
      waiting_in.pop_front();
      usbdevfs_urb* u = urb_of(urb);
      auto* buffer = static_cast<unsigned char*>(u->buffer);
      const std::size_t room = static_cast<std::size_t>(u->buffer_length) - header_size;
      const std::size_t n = std::min({reply.size(), static_cast<std::size_t>(request_size), room});
      std::memset(buffer, 0, header_size);
      buffer[0] = 2;  // DEV_DEP_MSG_IN
      buffer[1] = static_cast<unsigned char>(request_tag);
      buffer[2] = static_cast<unsigned char>(~request_tag);
      put_u32(buffer + 4, static_cast<std::uint32_t>(n));
      buffer[8] = n == reply.size() ? 1 : 0;  // EOM when this is the rest of the reply
      std::memcpy(buffer + header_size, reply.data(), n);
      reply.erase(0, n);
      std::size_t length = header_size + n;
      length = std::min((length + 3) & ~std::size_t{3}, static_cast<std::size_t>(u->buffer_length));
      request_tag = -1;
      finish(urb, 0, static_cast<int>(length));
    }
  }

  void bulk_out_message(const unsigned char* data, std::size_t length) {
    if (length < header_size) return;
    check_tag(data);
    const std::uint32_t size = get_u32(data + 4);
    if (data[0] == 1) {  // DEV_DEP_MSG_OUT
      ++counters.messages_out;
      const std::size_t n = std::min<std::size_t>(size, length - header_size);
      command.append(reinterpret_cast<const char*>(data + header_size), n);
      if (data[8] & 1) {  // EOM: the command is complete
        std::size_t start = 0;
        for (std::size_t end; (end = command.find('\n', start)) != std::string::npos;
             start = end + 1)
          run_command(command.substr(start, end - start));
        command.erase(0, start);
      }
    } else if (data[0] == 2) {  // REQUEST_DEV_DEP_MSG_IN
      ++counters.requests_in;
      request_tag = data[1];
      request_size = size;
    }
  }

  // Control URB: 8-byte setup packet, then the data stage. Returns the data length or -EPIPE.
  int control(unsigned char* buffer, int buffer_length) {
    const unsigned char type = buffer[0], request = buffer[1];
    const int value = buffer[2] | (buffer[3] << 8);
    const int length = buffer[6] | (buffer[7] << 8);
    unsigned char* out = buffer + 8;
    auto give = [&](std::vector<unsigned char> bytes) {
      const int n = std::min({static_cast<int>(bytes.size()), length, buffer_length - 8});
      std::memcpy(out, bytes.data(), static_cast<std::size_t>(n));
      return n;
    };
    if (type == 0x80 && request == 6 && (value >> 8) == 3) {  // GET_DESCRIPTOR(STRING)
      if ((value & 0xff) == 0) return give({4, 3, 0x09, 0x04});  // English (US)
      std::vector<unsigned char> text{0, 3};
      for (const char c : options.serial) {
        text.push_back(static_cast<unsigned char>(c));
        text.push_back(0);
      }
      text[0] = static_cast<unsigned char>(text.size());
      return give(text);
    }
    if (type == 0xa1 && request == 5) {  // INITIATE_CLEAR
      ++counters.clears;
      reply.clear();
      command.clear();
      request_tag = -1;
      return give({0x01});
    }
    if (type == 0xa1 && request == 6) return give({0x01, 0x00});  // CHECK_CLEAR_STATUS: done
    if (type == 0xa2 && request == 3) {                            // INITIATE_ABORT_BULK_IN
      ++counters.abort_bulk_in;
      const bool in_progress = request_tag >= 0 || !reply.empty();
      reply.clear();
      request_tag = -1;
      return give({static_cast<unsigned char>(in_progress ? 0x01 : 0x81),
                   static_cast<unsigned char>(value)});
    }
    if (type == 0xa2 && request == 4) return give({0x01, 0, 0, 0, 0, 0, 0, 0});
    if (type == 0xa2 && request == 1) {  // INITIATE_ABORT_BULK_OUT
      ++counters.abort_bulk_out;
      command.clear();
      return give({0x01, static_cast<unsigned char>(value)});
    }
    if (type == 0xa2 && request == 2) return give({0x01, 0, 0, 0, 0, 0, 0, 0});
    return -EPIPE;  // anything else stalls, as a real device would
  }

  gboolean on_ioctl(UMockdevIoctlClient* client) {
    std::lock_guard<std::mutex> lock(mutex);
    const gulong request = umockdev_ioctl_client_get_request(client);
    UMockdevIoctlData* arg = umockdev_ioctl_client_get_arg(client);
    const bool reap = request == USBDEVFS_REAPURB || request == USBDEVFS_REAPURBNDELAY;
    // A node of an earlier enumeration is gone for good; the present one while the meter boots.
    const char* devnode = umockdev_ioctl_client_get_devnode(client);
    const bool retired = devnode != nullptr && node() != devnode;
    if ((down() || retired) && !reap && request != USBDEVFS_DISCARDURB) {
      umockdev_ioctl_client_complete(client, -1, ENODEV);
      return TRUE;
    }
    switch (request) {
      case USBDEVFS_GET_CAPABILITIES: {
        UMockdevIoctlData* caps = umockdev_ioctl_data_resolve(arg, 0, sizeof(guint32), nullptr);
        const guint32 value = USBDEVFS_CAP_BULK_CONTINUATION | USBDEVFS_CAP_NO_PACKET_SIZE_LIM |
                              USBDEVFS_CAP_REAP_AFTER_DISCONNECT | USBDEVFS_CAP_ZERO_PACKET;
        std::memcpy(caps->data, &value, sizeof value);
        g_object_unref(caps);
        umockdev_ioctl_client_complete(client, 0, 0);
        return TRUE;
      }
      case USBDEVFS_CLAIMINTERFACE:
      case USBDEVFS_RELEASEINTERFACE:
      case USBDEVFS_DISCONNECT_CLAIM:
      case USBDEVFS_SETINTERFACE:
      case USBDEVFS_CLEAR_HALT:
      case USBDEVFS_RESET:
      case USBDEVFS_RESETEP:
        umockdev_ioctl_client_complete(client, 0, 0);
        return TRUE;
      case USBDEVFS_GETDRIVER:
      case USBDEVFS_IOCTL:
        umockdev_ioctl_client_complete(client, -1, ENODATA);  // no kernel driver bound
        return TRUE;
      case USBDEVFS_SUBMITURB: {
        UMockdevIoctlData* data = umockdev_ioctl_data_resolve(arg, 0, sizeof(usbdevfs_urb), nullptr);
        auto* u = reinterpret_cast<usbdevfs_urb*>(data->data);
        UMockdevIoctlData* buffer = umockdev_ioctl_data_resolve(
            data, G_STRUCT_OFFSET(usbdevfs_urb, buffer), static_cast<gsize>(u->buffer_length),
            nullptr);
        if (buffer != nullptr) g_object_unref(buffer);  // the parent keeps the resolved copy
        Urb urb{data};
        auto* bytes = static_cast<unsigned char*>(u->buffer);
        if (u->type == USBDEVFS_URB_TYPE_CONTROL && u->buffer_length >= 8) {
          const int n = control(bytes, u->buffer_length);
          finish(urb, n < 0 ? n : 0, n < 0 ? 0 : n);
        } else if (u->type == USBDEVFS_URB_TYPE_BULK && u->endpoint == bulk_out &&
                   stall_out.exchange(false)) {
          finish(urb, -EPIPE, 0);
        } else if (u->type == USBDEVFS_URB_TYPE_BULK && u->endpoint == bulk_out) {
          bulk_out_message(bytes, static_cast<std::size_t>(u->buffer_length));
          if (down()) {  // the command took the device off the bus
            g_object_unref(data);
            umockdev_ioctl_client_complete(client, -1, ENODEV);
            return TRUE;
          }
          finish(urb, 0, u->buffer_length);
          answer_bulk_in();
        } else if (u->type == USBDEVFS_URB_TYPE_BULK && u->endpoint == bulk_in &&
                   u->buffer_length > static_cast<int>(header_size)) {
          waiting_in.push_back(urb);
          answer_bulk_in();
        } else {
          g_object_unref(data);
          umockdev_ioctl_client_complete(client, -1, EINVAL);
          return TRUE;
        }
        umockdev_ioctl_client_complete(client, 0, 0);
        return TRUE;
      }
      case USBDEVFS_REAPURB:
      case USBDEVFS_REAPURBNDELAY: {
        if (done.empty()) {
          umockdev_ioctl_client_complete(client, -1, EAGAIN);
          return TRUE;
        }
        Urb urb = done.front();
        done.pop_front();
        UMockdevIoctlData* pointer = umockdev_ioctl_data_resolve(arg, 0, sizeof(gpointer), nullptr);
        umockdev_ioctl_data_set_ptr(pointer, 0, urb.data);
        g_object_unref(pointer);
        g_object_unref(urb.data);
        umockdev_ioctl_client_complete(client, 0, 0);
        return TRUE;
      }
      case USBDEVFS_DISCARDURB: {
        gulong address = 0;
        std::memcpy(&address, arg->data, sizeof address);
        for (auto it = waiting_in.begin(); it != waiting_in.end(); ++it) {
          if (it->data->client_addr == address) {
            ++counters.discarded_urbs;
            Urb urb = *it;
            waiting_in.erase(it);
            finish(urb, -ENOENT, 0);
            umockdev_ioctl_client_complete(client, 0, 0);
            return TRUE;
          }
        }
        umockdev_ioctl_client_complete(client, -1, EINVAL);  // already finished
        return TRUE;
      }
      default:
        return FALSE;
    }
  }

  static gboolean on_ioctl_signal(UMockdevIoctlBase*, UMockdevIoctlClient* client, gpointer self) {
    return static_cast<Impl*>(self)->on_ioctl(client);
  }
};

UsbtmcSimDevice::UsbtmcSimDevice(sim::SimDetector& detector, UsbtmcDeviceOptions options)
    : impl_(std::make_unique<Impl>(detector, std::move(options))) {
  if (!in_umockdev())
    throw std::runtime_error("UsbtmcSimDevice needs umockdev: run the test under umockdev-wrapper");
  impl_->testbed = umockdev_testbed_new();
  impl_->handler = umockdev_ioctl_base_new();
  g_signal_connect(impl_->handler, "handle-ioctl", G_CALLBACK(&Impl::on_ioctl_signal), impl_.get());
  impl_->enumerate(impl_->devnum.load());
  impl_->enumerator = std::thread([this] { impl_->run_enumerator(); });
}

UsbtmcSimDevice::~UsbtmcSimDevice() {
  {
    std::lock_guard<std::mutex> lock(impl_->enumerator_mutex);
    impl_->stopping = true;
    impl_->enumerator_wake.notify_all();
  }
  if (impl_->enumerator.joinable()) impl_->enumerator.join();
  if (impl_->testbed != nullptr) g_object_unref(impl_->testbed);
  if (impl_->handler != nullptr) g_object_unref(impl_->handler);
  std::lock_guard<std::mutex> lock(impl_->mutex);
  for (auto& urb : impl_->waiting_in) g_object_unref(urb.data);
  for (auto& urb : impl_->done) g_object_unref(urb.data);
}

const UsbtmcSimDevice::Counters& UsbtmcSimDevice::counters() const { return impl_->counters; }
void UsbtmcSimDevice::stall_next_bulk_out() { impl_->stall_out = true; }
std::string UsbtmcSimDevice::devnode() const { return impl_->node(); }

}  // namespace gonio::test
