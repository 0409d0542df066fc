// phil_rio.hpp — header-only C++ wrapper over phil_rio.h (C++17). Link with -lphilrio.
//
//   phil::Client phil;                                   // a member of your Robot class
//   phil.Start(1234);                                    // RobotInit; returns PHIL_OK or an error
//   phil.FeedDifferential(frc::Timer::GetFPGATimestamp().value(), yaw_rad, yaw_rate_rad_s,
//                         left_m, right_m, left_mps, right_mps);   // RobotPeriodic
//   if (auto p = phil.LatestPose()) { /* p->x_m, p->y_m, p->yaw_rad, p->timestamp_fpga_s */ }
//
// Nothing here throws: every call returns the C code (PHIL_OK, PHIL_QUEUE_FULL or PHIL_ERR_*) or
// an empty std::optional, and phil::Client::LastError() says why. The destructor closes and frees.
//
// Without the library. Linked normally (-lphilrio, what the vendordep does), a program cannot be
// built where there is no libphilrio for the platform, and one built against it does not start
// without it (the dynamic loader refuses). Define PHIL_RIO_RUNTIME_LOAD before including this
// header (and do not link -lphilrio) to load the library when the first Client is made instead:
// dlopen("libphilrio.so") (.dylib on macOS, LoadLibrary("philrio.dll") on Windows; PHIL_RIO_LIB
// names another file). Where it cannot be loaded, one warning goes to stderr, every call returns
// PHIL_ERR_NO_LIBRARY, LatestPose() is empty, and the robot program keeps running without phil.
// (On Linux, link -ldl with glibc older than 2.34.)
#ifndef PHIL_RIO_HPP
#define PHIL_RIO_HPP

#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>

#include "phil_rio.h"

#ifdef PHIL_RIO_RUNTIME_LOAD
#if defined(_WIN32)
#include <windows.h>
#else
#include <dlfcn.h>
#endif
#endif

namespace phil {

using Pose = phil_pose;
using Status = phil_client_status;

namespace detail {

// The C functions the wrapper calls, through one table: linked directly, or loaded at run time.
struct Api {
    decltype(&phil_abi_check) abi_check = nullptr;
    decltype(&phil_now_us) now_us = nullptr;
    decltype(&phil_client_new) client_new = nullptr;
    decltype(&phil_client_free) client_free = nullptr;
    decltype(&phil_config_init) config_init = nullptr;
    decltype(&phil_start) start = nullptr;
    decltype(&phil_close) close = nullptr;
    decltype(&phil_feed_fpga) feed_fpga = nullptr;
    decltype(&phil_set_pose_fpga) set_pose_fpga = nullptr;
    decltype(&phil_start_recording) start_recording = nullptr;
    decltype(&phil_stop_recording) stop_recording = nullptr;
    decltype(&phil_latest_pose) latest_pose = nullptr;
    decltype(&phil_status) status = nullptr;
    decltype(&phil_error_name) error_name = nullptr;
    decltype(&phil_last_error) last_error = nullptr;
    std::string load_error;  // why the library is not there (runtime loading only)
    bool ok() const noexcept { return client_new != nullptr; }
};

#ifndef PHIL_RIO_RUNTIME_LOAD
inline const Api &api() noexcept {
    static const Api a = [] {
        Api t;
        t.abi_check = &phil_abi_check;
        t.now_us = &phil_now_us;
        t.client_new = &phil_client_new;
        t.client_free = &phil_client_free;
        t.config_init = &phil_config_init;
        t.start = &phil_start;
        t.close = &phil_close;
        t.feed_fpga = &phil_feed_fpga;
        t.set_pose_fpga = &phil_set_pose_fpga;
        t.start_recording = &phil_start_recording;
        t.stop_recording = &phil_stop_recording;
        t.latest_pose = &phil_latest_pose;
        t.status = &phil_status;
        t.error_name = &phil_error_name;
        t.last_error = &phil_last_error;
        return t;
    }();
    return a;
}
#else
inline const Api &api() noexcept {
    // Loaded once, the first time it is needed (thread-safe: a function-local static).
    static const Api a = [] {
        Api t;
        const char *env = std::getenv("PHIL_RIO_LIB");
#if defined(_WIN32)
        const char *file = env && *env ? env : "philrio.dll";
        HMODULE h = LoadLibraryA(file);
        auto sym = [h](const char *name) {
            return h ? reinterpret_cast<void *>(GetProcAddress(h, name)) : nullptr;
        };
        std::string why = h ? "" : "LoadLibrary failed";
#else
#if defined(__APPLE__)
        const char *file = env && *env ? env : "libphilrio.dylib";
#else
        const char *file = env && *env ? env : "libphilrio.so";
#endif
        void *h = dlopen(file, RTLD_NOW | RTLD_LOCAL);
        std::string why = h ? "" : dlerror();
        auto sym = [h](const char *name) { return h ? dlsym(h, name) : nullptr; };
#endif
        bool all = h != nullptr;
        auto get = [&](auto &fn, const char *name) {
            void *p = sym(name);
            if (!p) {
                all = false;
                if (h && why.empty()) why = std::string("no symbol ") + name;
                return;
            }
            fn = reinterpret_cast<std::remove_reference_t<decltype(fn)>>(p);
        };
        get(t.abi_check, "phil_abi_check");
        get(t.now_us, "phil_now_us");
        get(t.client_new, "phil_client_new");
        get(t.client_free, "phil_client_free");
        get(t.config_init, "phil_config_init");
        get(t.start, "phil_start");
        get(t.close, "phil_close");
        get(t.feed_fpga, "phil_feed_fpga");
        get(t.set_pose_fpga, "phil_set_pose_fpga");
        get(t.start_recording, "phil_start_recording");
        get(t.stop_recording, "phil_stop_recording");
        get(t.latest_pose, "phil_latest_pose");
        get(t.status, "phil_status");
        get(t.error_name, "phil_error_name");
        get(t.last_error, "phil_last_error");
        if (all && t.abi_check(PHIL_ABI_VERSION, sizeof(phil_config), sizeof(phil_imu),
                               sizeof(phil_drive), sizeof(phil_pose), sizeof(phil_client_status),
                               sizeof(phil_vision)) != PHIL_OK) {
            all = false;
            why = "the library was built with another phil_rio.h (ABI check failed)";
        }
        if (!all) {
            Api none;
            none.load_error = std::string("phil: native library '") + file + "' not loaded (" +
                              why + "); phil is disabled: calls return PHIL_ERR_NO_LIBRARY and " +
                              "LatestPose() is empty.";
            std::fprintf(stderr, "WARNING: %s\n", none.load_error.c_str());
            std::fflush(stderr);
            return none;
        }
        return t;
    }();
    return a;
}
#endif

}  // namespace detail

class Client {
  public:
    Client() noexcept : c_(Lib().ok() ? Lib().client_new() : nullptr) {}
    ~Client() {
        if (Lib().ok()) Lib().client_free(c_);
    }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;
    Client(Client &&o) noexcept : c_(std::exchange(o.c_, nullptr)) {}
    Client &operator=(Client &&o) noexcept {
        if (this != &o) {
            if (Lib().ok()) Lib().client_free(c_);
            c_ = std::exchange(o.c_, nullptr);
        }
        return *this;
    }

    /// True if the library is there (always, when linked; see "Without the library" above).
    static bool Available() noexcept { return Lib().ok(); }

    /// Header and library agree on every struct (PHIL_OK), or PHIL_ERR_ABI.
    static int32_t CheckAbi() noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().abi_check(PHIL_ABI_VERSION, sizeof(phil_config), sizeof(phil_imu),
                               sizeof(phil_drive), sizeof(phil_pose), sizeof(phil_client_status),
                               sizeof(phil_vision));
    }

    /// The library's robot clock (CLOCK_MONOTONIC, µs).
    static uint64_t NowUs() noexcept {
        if (Lib().ok()) return Lib().now_us();
        return static_cast<uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                                         std::chrono::steady_clock::now().time_since_epoch())
                                         .count());
    }

    /// Starts talking to the co-processor of `team` (10.TE.AM.11:5808, or `coproc_addr`,
    /// "HOST[:PORT]").
    int32_t Start(uint32_t team, const char *coproc_addr = nullptr) noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        phil_config cfg;
        Lib().config_init(&cfg, team);
        cfg.coproc_addr = coproc_addr;
        return Start(cfg);
    }
    int32_t Start(const phil_config &cfg) noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().start(c_, &cfg);
    }
    int32_t Close() noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().close(c_);
    }

    /// One loop's reads, stamped with the FPGA time they were taken (seconds). NaN yaw or rate:
    /// the gyro does not provide it.
    int32_t FeedDifferential(double fpga_s, double yaw_rad, double yaw_rate_rad_s, double left_m,
                             double right_m, double left_mps, double right_mps) noexcept {
        return FeedDifferential(fpga_s, yaw_rad, yaw_rate_rad_s, left_m, right_m, left_mps,
                                right_mps, {NAN, NAN, NAN});
    }
    /// The same with the IMU's accelerometer: specific force along robot x (forward), y (left),
    /// z (up), m/s², gravity included (at rest z is about +9.81), as SystemCore's OnboardIMU
    /// GetAccelX/Y/Z give it. A NaN axis: no accelerometer reading.
    int32_t FeedDifferential(double fpga_s, double yaw_rad, double yaw_rate_rad_s, double left_m,
                             double right_m, double left_mps, double right_mps,
                             const std::array<double, 3> &accel_m_s2) noexcept {
        phil_drive d{};
        d.kind = PHIL_DRIVE_DIFFERENTIAL;
        d.left_m = left_m;
        d.right_m = right_m;
        d.left_mps = left_mps;
        d.right_mps = right_mps;
        phil_imu imu = Imu(yaw_rad, yaw_rate_rad_s, accel_m_s2);
        return Feed(fpga_s, imu.valid ? &imu : nullptr, &d);
    }
    int32_t FeedChassisSpeeds(double fpga_s, double yaw_rad, double yaw_rate_rad_s, double vx_mps,
                              double vy_mps, double omega_rad_s,
                              const std::array<double, 3> &accel_m_s2 = {NAN, NAN,
                                                                         NAN}) noexcept {
        phil_drive d{};
        d.kind = PHIL_DRIVE_CHASSIS_SPEEDS;
        d.vx_mps = vx_mps;
        d.vy_mps = vy_mps;
        d.omega_rad_s = omega_rad_s;
        phil_imu imu = Imu(yaw_rad, yaw_rate_rad_s, accel_m_s2);
        return Feed(fpga_s, imu.valid ? &imu : nullptr, &d);
    }
    /// Any IMU / drive reading (either may be null), FPGA time.
    int32_t Feed(double fpga_s, const phil_imu *imu, const phil_drive *drive) noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().feed_fpga(c_, fpga_s, imu, drive);
    }
    /// "The robot is here" (WPILib ResetPosition), FPGA time.
    int32_t SetPose(double fpga_s, double x_m, double y_m, double yaw_rad) noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().set_pose_fpga(c_, fpga_s, x_m, y_m, yaw_rad);
    }
    /// Asks the co-processor to start recording into a new .wpilog named after `label` (e.g. in
    /// AutonomousInit); its [record] must be enabled. Never blocks.
    int32_t StartRecording(const char *label) noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().start_recording(c_, label);
    }
    /// Asks the co-processor to stop recording.
    int32_t StopRecording() noexcept {
        if (!Lib().ok()) return PHIL_ERR_NO_LIBRARY;
        return Lib().stop_recording(c_);
    }

    /// The newest fused pose, or empty (no pose yet, not started, closed: see LastError()).
    std::optional<Pose> LatestPose() const noexcept {
        if (!Lib().ok()) return std::nullopt;
        Pose p{};
        if (Lib().latest_pose(c_, &p) != PHIL_OK) return std::nullopt;
        return p;
    }
    std::optional<Status> GetStatus() const noexcept {
        if (!Lib().ok()) return std::nullopt;
        Status s{};
        if (Lib().status(c_, &s) != PHIL_OK) return std::nullopt;
        return s;
    }

    phil_client *get() const noexcept { return c_; }

    /// This thread's last error message.
    static std::string LastError() {
        if (!Lib().ok()) return Lib().load_error;
        std::string s(Lib().last_error(nullptr, 0), '\0');
        if (!s.empty()) Lib().last_error(&s[0], s.size() + 1);
        return s;
    }
    static const char *ErrorName(int32_t code) noexcept {
        if (Lib().ok()) return Lib().error_name(code);
        return code == PHIL_ERR_NO_LIBRARY ? "PHIL_ERR_NO_LIBRARY" : "PHIL_ERR_UNKNOWN";
    }

    /// An IMU reading: NaN yaw, rate or any accelerometer axis leaves that part out.
    static phil_imu Imu(double yaw_rad, double yaw_rate_rad_s,
                        const std::array<double, 3> &accel_m_s2 = {NAN, NAN, NAN}) noexcept {
        phil_imu imu{};
        if (!std::isnan(yaw_rad)) {
            imu.valid |= PHIL_IMU_YAW;
            imu.yaw_rad = yaw_rad;
        }
        if (!std::isnan(yaw_rate_rad_s)) {
            imu.valid |= PHIL_IMU_RATE;
            imu.rate_rad_s[2] = yaw_rate_rad_s;
        }
        if (!std::isnan(accel_m_s2[0]) && !std::isnan(accel_m_s2[1]) &&
            !std::isnan(accel_m_s2[2])) {
            imu.valid |= PHIL_IMU_ACCEL;
            for (int i = 0; i < 3; i++) imu.accel_m_s2[i] = accel_m_s2[i];
        }
        return imu;
    }

  private:
    static const detail::Api &Lib() noexcept { return detail::api(); }

    phil_client *c_;
};

}  // namespace phil

#endif  // PHIL_RIO_HPP
