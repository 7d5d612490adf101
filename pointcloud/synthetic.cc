#include "pointcloud/synthetic.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

namespace hitpr::pointcloud {

SyntheticScene MakeStreetScene(const SceneOptions& o) {
  SyntheticScene scene;
  scene.loop_width = o.loop_width;
  scene.loop_height = o.loop_height;
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  // Walk each side of the rectangle and place buildings on its outer and inner side.
  struct Side {
    float x0, y0, x1, y1;
  };
  const float w = o.loop_width, h = o.loop_height;
  const Side sides[] = {{0, 0, w, 0}, {w, 0, w, h}, {w, h, 0, h}, {0, h, 0, 0}};
  for (const Side& s : sides) {
    const float len = std::hypot(s.x1 - s.x0, s.y1 - s.y0);
    const float dx = (s.x1 - s.x0) / len, dy = (s.y1 - s.y0) / len;
    const float nx = -dy, ny = dx;  // left normal (towards the inside of the loop)
    for (int side = -1; side <= 1; side += 2) {
      float t = u(rng) * 4.f;
      while (t < len) {
        const float length = 6.f + u(rng) * 18.f;
        const float depth = 6.f + u(rng) * 10.f;
        const float height = 3.f + u(rng) * 15.f;
        const float gap = 1.f + u(rng) * 8.f;
        const float setback = o.setback + u(rng) * 4.f;
        if (u(rng) < 0.8f) {
          // Corner points of the footprint in world coordinates.
          const float a0 = t, a1 = std::min(t + length, len);
          const float b0 = side * setback, b1 = side * (setback + depth);
          float xs[4], ys[4];
          const float as[2] = {a0, a1}, bs[2] = {b0, b1};
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < 2; ++j) {
              xs[2 * i + j] = s.x0 + dx * as[i] + nx * bs[j];
              ys[2 * i + j] = s.y0 + dy * as[i] + ny * bs[j];
            }
          SyntheticBox b;
          b.min = {*std::min_element(xs, xs + 4), *std::min_element(ys, ys + 4), 0.f};
          b.max = {*std::max_element(xs, xs + 4), *std::max_element(ys, ys + 4), height};
          scene.boxes.push_back(b);
        }
        // A pole or a parked car in front of some buildings.
        const float r = u(rng);
        const float along = t + u(rng) * length;
        if (along < len) {
          const float px = s.x0 + dx * along, py = s.y0 + dy * along;
          if (r < 0.35f) {
            const float off = side * (o.setback - 2.f);
            scene.poles.push_back(
                {px + nx * off, py + ny * off, 0.15f + 0.1f * u(rng), 4.f + 5.f * u(rng)});
          } else if (r < 0.6f) {
            const float off = side * (3.2f + u(rng));
            const float cx = px + nx * off, cy = py + ny * off;
            const float half_l = 2.2f, half_w = 0.9f;
            const bool along_x = std::fabs(dx) > 0.5f;
            SyntheticBox car;
            car.min = {cx - (along_x ? half_l : half_w), cy - (along_x ? half_w : half_l), 0.2f};
            car.max = {cx + (along_x ? half_l : half_w), cy + (along_x ? half_w : half_l), 1.5f};
            scene.boxes.push_back(car);
          }
        }
        t += length + gap;
      }
    }
  }
  return scene;
}

namespace {

// Ray / axis-aligned box intersection (slab method); returns the entry distance or +inf.
float HitBox(const float o[3], const float d[3], const SyntheticBox& b) {
  float t0 = 0.f, t1 = std::numeric_limits<float>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (std::fabs(d[a]) < 1e-9f) {
      if (o[a] < b.min[a] || o[a] > b.max[a]) return std::numeric_limits<float>::infinity();
      continue;
    }
    float ta = (b.min[a] - o[a]) / d[a], tb = (b.max[a] - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
    if (t0 > t1) return std::numeric_limits<float>::infinity();
  }
  return t0 > 1e-4f ? t0 : std::numeric_limits<float>::infinity();
}

float HitPole(const float o[3], const float d[3], const SyntheticPole& p) {
  const float ox = o[0] - p.x, oy = o[1] - p.y;
  const float a = d[0] * d[0] + d[1] * d[1];
  if (a < 1e-12f) return std::numeric_limits<float>::infinity();
  const float b = 2 * (ox * d[0] + oy * d[1]);
  const float c = ox * ox + oy * oy - p.radius * p.radius;
  const float disc = b * b - 4 * a * c;
  if (disc < 0) return std::numeric_limits<float>::infinity();
  const float t = (-b - std::sqrt(disc)) / (2 * a);
  if (t <= 1e-4f) return std::numeric_limits<float>::infinity();
  const float z = o[2] + t * d[2];
  return (z >= 0 && z <= p.height) ? t : std::numeric_limits<float>::infinity();
}

}  // namespace

PointCloud ScanScene(const SyntheticScene& scene, float x, float y, float yaw,
                     const LidarOptions& o) {
  std::mt19937_64 rng(o.seed ^
                      static_cast<uint64_t>(std::lround(x * 1000) * 31 + std::lround(y * 1000)));
  std::normal_distribution<float> noise(0.f, o.noise);
  const float origin[3] = {x, y, o.sensor_height};
  // Only objects within range can be hit: cull once per scan.
  std::vector<const SyntheticBox*> boxes;
  for (const auto& b : scene.boxes) {
    const float cx = std::clamp(x, b.min[0], b.max[0]), cy = std::clamp(y, b.min[1], b.max[1]);
    if (std::hypot(cx - x, cy - y) < o.max_range) boxes.push_back(&b);
  }
  std::vector<const SyntheticPole*> poles;
  for (const auto& p : scene.poles)
    if (std::hypot(p.x - x, p.y - y) < o.max_range + 1) poles.push_back(&p);
  PointCloud cloud;
  cloud.Reserve(static_cast<std::size_t>(o.beams) * o.azimuth_steps, true);
  const float cy = std::cos(yaw), sy = std::sin(yaw);
  for (int beam = 0; beam < o.beams; ++beam) {
    const float el = (o.min_elevation_deg + (o.max_elevation_deg - o.min_elevation_deg) * beam /
                                                std::max(1, o.beams - 1)) *
                     float(M_PI) / 180.f;
    for (int s = 0; s < o.azimuth_steps; ++s) {
      const float az = 2.f * float(M_PI) * s / o.azimuth_steps;
      // Direction in the sensor frame, then rotated into the world by yaw.
      const float ls[3] = {std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el)};
      const float d[3] = {cy * ls[0] - sy * ls[1], sy * ls[0] + cy * ls[1], ls[2]};
      float t = std::numeric_limits<float>::infinity();
      float intensity = 0.1f;
      if (d[2] < -1e-6f) t = -origin[2] / d[2];
      for (const auto* b : boxes) {
        const float tb = HitBox(origin, d, *b);
        if (tb < t) {
          t = tb;
          intensity = 0.5f;
        }
      }
      for (const auto* p : poles) {
        const float tp = HitPole(origin, d, *p);
        if (tp < t) {
          t = tp;
          intensity = 0.9f;
        }
      }
      if (!(t < o.max_range)) continue;
      t += noise(rng);
      cloud.Add(t * ls[0], t * ls[1], t * ls[2] + 0.f, intensity);
    }
  }
  // Sensor frame has its origin at the sensor: the ground is at z = -sensor_height.
  return cloud;
}

std::vector<Pose> DrivePoses(const SyntheticScene& scene, float spacing, float laps, float start) {
  const float w = scene.loop_width, h = scene.loop_height;
  const float perimeter = 2 * (w + h);
  std::vector<Pose> poses;
  const int n = static_cast<int>(std::floor(perimeter * laps / spacing));
  for (int i = 0; i < n; ++i) {
    float s = std::fmod(start + i * spacing, perimeter);
    float x, y, yaw;
    if (s < w) {
      x = s;
      y = 0;
      yaw = 0;
    } else if ((s -= w) < h) {
      x = w;
      y = s;
      yaw = float(M_PI) / 2;
    } else if ((s -= h) < w) {
      x = w - s;
      y = h;
      yaw = float(M_PI);
    } else {
      s -= w;
      x = 0;
      y = h - s;
      yaw = -float(M_PI) / 2;
    }
    Pose p;
    p.position = {x, y, 0};
    p.orientation = {std::cos(yaw / 2), 0, 0, std::sin(yaw / 2)};
    poses.push_back(p);
  }
  return poses;
}

}  // namespace hitpr::pointcloud
