// Small 3-vector templated on the scalar, so model code runs in double and in ceres::Jet.
#pragma once

#include <cmath>

namespace gonio::analysis {

template <class T>
struct Vec3 {
  T x{}, y{}, z{};

  Vec3() = default;
  Vec3(T x_, T y_, T z_) : x(x_), y(y_), z(z_) {}
  // Lifts a double vector into a Jet vector (constant, no derivative).
  template <class U>
  explicit Vec3(const Vec3<U>& v) : x(T(v.x)), y(T(v.y)), z(T(v.z)) {}

  Vec3 operator+(const Vec3& b) const { return {x + b.x, y + b.y, z + b.z}; }
  Vec3 operator-(const Vec3& b) const { return {x - b.x, y - b.y, z - b.z}; }
  Vec3 operator-() const { return {-x, -y, -z}; }
  Vec3 operator*(const T& s) const { return {x * s, y * s, z * s}; }
  Vec3 operator/(const T& s) const { return {x / s, y / s, z / s}; }
};

template <class T>
Vec3<T> operator*(const T& s, const Vec3<T>& v) {
  return v * s;
}

template <class T>
T dot(const Vec3<T>& a, const Vec3<T>& b) {
  return a.x * b.x + a.y * b.y + a.z * b.z;
}

template <class T>
Vec3<T> cross(const Vec3<T>& a, const Vec3<T>& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}

template <class T>
T length_squared(const Vec3<T>& v) {
  return dot(v, v);
}

template <class T>
T length(const Vec3<T>& v) {
  using std::sqrt;
  return sqrt(dot(v, v));
}

// Caller guarantees a non-zero vector (asserted where it matters by the caller's own guard).
template <class T>
Vec3<T> normalize(const Vec3<T>& v) {
  return v / length(v);
}

// sin^2 of the angle to +z from x^2 + y^2, not 1 - cos^2 (no cancellation near the normal).
template <class T>
T sin2_theta(const Vec3<T>& v) {
  return v.x * v.x + v.y * v.y;
}

using Vec3d = Vec3<double>;

// Unit vector from polar angle theta (from +z) and azimuth phi, in radians.
inline Vec3d spherical_direction(double theta, double phi) {
  return {std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi), std::cos(theta)};
}

// An orthonormal frame (s, t, n) around a unit n (Duff et al. 2017, branchless).
struct Frame {
  Vec3d s, t, n;
  explicit Frame(const Vec3d& n_) : n(n_) {
    const double sign = std::copysign(1.0, n.z);
    const double a = -1.0 / (sign + n.z);
    const double b = n.x * n.y * a;
    s = {1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x};
    t = {b, sign + n.y * n.y * a, -n.y};
  }
  Vec3d to_world(const Vec3d& v) const { return s * v.x + t * v.y + n * v.z; }
  Vec3d to_local(const Vec3d& v) const { return {dot(v, s), dot(v, t), dot(v, n)}; }
};

}  // namespace gonio::analysis
