/* Test-only LD_PRELOAD shim that lets libserialport 0.1.1 open pseudo-terminals
 * (docs/detector-protocol.md, "Testing"). libserialport refuses ptys twice:
 *  1. sp_get_port_by_name looks the port up in /sys/class/tty/<name>, which has no pts entries:
 *     lstat/readlink of /sys/class/tty/pts/N are answered as a symlink to a virtual tty device;
 *  2. sp_open reads and sets the modem lines (TIOCMGET/TIOCMBIS/TIOCMBIC), which ptys lack:
 *     when the real ioctl fails with ENOTTY or EINVAL on a tty, it succeeds with DTR/RTS/CTS/DSR/CD.
 * Every other call goes to the real function untouched. Never linked into production code. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>

static const char sys_prefix[] = "/sys/class/tty/pts/";

/* ISO C has no object-to-function pointer conversion; POSIX guarantees the representation. */
static void* next_symbol(const char* name) { return dlsym(RTLD_NEXT, name); }
typedef int (*lstat_fn)(const char*, struct stat*);
typedef int (*lxstat_fn)(int, const char*, struct stat*);
typedef ssize_t (*readlink_fn)(const char*, char*, size_t);
typedef int (*ioctl_fn)(int, unsigned long, ...);

#define REAL(type, name, variable) \
  type variable;                   \
  do {                             \
    void* symbol = next_symbol(name); \
    memcpy(&variable, &symbol, sizeof variable); \
  } while (0)

/* "/sys/class/tty/pts/N" exactly (N digits): the lookup libserialport makes for /dev/pts/N. */
static int is_pts_sys_path(const char* path) {
  if (path == NULL || strncmp(path, sys_prefix, sizeof sys_prefix - 1) != 0) return 0;
  const char* n = path + sizeof sys_prefix - 1;
  if (*n == '\0') return 0;
  for (; *n != '\0'; ++n)
    if (*n < '0' || *n > '9') return 0;
  return 1;
}

static void fake_link_stat(struct stat* buf) {
  memset(buf, 0, sizeof *buf);
  buf->st_mode = S_IFLNK | 0777;
  buf->st_nlink = 1;
}

int lstat(const char* path, struct stat* buf) {
  if (is_pts_sys_path(path)) {
    fake_link_stat(buf);
    return 0;
  }
  REAL(lstat_fn, "lstat", real);
  return real(path, buf);
}

/* libserialport 0.1.1 on Debian 12 was built against the old stat ABI and calls __lxstat. */
int __lxstat(int version, const char* path, struct stat* buf) {
  if (is_pts_sys_path(path)) {
    fake_link_stat(buf);
    return 0;
  }
  REAL(lxstat_fn, "__lxstat", real);
  return real(version, path, buf);
}

ssize_t readlink(const char* path, char* buf, size_t size) {
  if (is_pts_sys_path(path)) {
    /* A virtual (non-USB, non-Bluetooth) tty: libserialport reports a native port. */
    char target[64];
    const int n = snprintf(target, sizeof target, "../../devices/virtual/tty/pts%s",
                           path + sizeof sys_prefix - 1);
    size_t length = n < 0 ? 0 : (size_t)n;
    if (length > size) length = size;
    memcpy(buf, target, length);
    return (ssize_t)length;
  }
  REAL(readlink_fn, "readlink", real);
  return real(path, buf, size);
}

int ioctl(int fd, unsigned long request, ...) {
  va_list args;
  va_start(args, request);
  void* argument = va_arg(args, void*);
  va_end(args);
  REAL(ioctl_fn, "ioctl", real);
  const int rc = real(fd, request, argument);
  if (rc == 0 || (errno != ENOTTY && errno != EINVAL)) return rc;
  const int saved = errno;
  if (!isatty(fd)) {
    errno = saved;
    return rc;
  }
  switch (request) {
    case TIOCMGET:
      *(int*)argument = TIOCM_DTR | TIOCM_RTS | TIOCM_CTS | TIOCM_DSR | TIOCM_CD;
      return 0;
    case TIOCMSET:
    case TIOCMBIS:
    case TIOCMBIC:
      return 0;
    default:
      errno = saved;
      return rc;
  }
}
