// The rig's device logic: protocol handling, boot-safe state, the communication watchdog and the
// latched over-pressure trip, with the hardware behind a small interface (portable: no mbed
// headers, no heap, no exceptions). hardware/emulator.py (DeviceLogic) mirrors this class; both
// follow the behaviour description in hardware/firmware/README.md.
#pragma once
#include <cstddef>
#include <cstdint>

#include "protocol.h"

namespace softpneu {

constexpr uint8_t kFirmwareMajor = 1;
constexpr uint8_t kFirmwareMinor = 0;
constexpr uint8_t kFirmwarePatch = 0;
constexpr uint8_t kMaxAdcSamples = 15;

// What the device needs from the board (main.cpp: PwmOut, AnalogIn, Timer, BufferedSerial).
class Hal {
public:
    virtual void servo_write_us(uint8_t ch, uint16_t pulse_us) = 0;  // 50 Hz servo pulse width
    virtual uint16_t adc_read(uint8_t ch) = 0;                         // one sample, 0..65535
    virtual uint32_t now_us() = 0;                                     // free-running, wraps at 2^32
    virtual void tx(const uint8_t* data, size_t n) = 0;                // bytes to the host

protected:
    ~Hal() = default;
};

struct Config {
    uint8_t channels = 1;                      // 1..kMaxChannels
    uint16_t servo_min_us = 750;               // accepted pulse range (Parallax standard servo)
    uint16_t servo_max_us = 2250;
    uint16_t servo_closed_us = 750;            // the pulse that closes a needle valve
    uint16_t watchdog_ms = 100;                // no valid frame this long while armed: disarm
    uint16_t hard_limit_counts[kMaxChannels] = {47000, 47000, 47000, 47000};  // trips at or above
    uint8_t adc_samples = 5;                   // pressure = median of this many samples (odd, <= 15)
    uint32_t sample_period_us = 1000;          // pressure sampling period
    uint16_t sensor_low_counts = 16;           // a median at or below: sensor unplugged
    uint16_t sensor_high_counts = 65519;       // at or above: sensor shorted to the rail
    uint32_t board_id = 0x17680001;
};

// Checks a configuration; returns nullptr if valid, else what is wrong.
const char* check_config(const Config& c);

class Device {
public:
    Device(Hal& hal, const Config& cfg, bool hw_reset = false);

    // Power-up: valves closed, disarmed, flag BOOT, a first pressure sample.
    void begin();
    // Bytes from the host: frames are answered as they complete.
    void rx(const uint8_t* data, size_t n);
    // Call as often as possible from the main loop: pressure sampling, trip, sensor check, watchdog.
    void poll();

    bool armed() const { return armed_; }
    bool tripped() const { return tripped_; }
    uint16_t flags() const;
    uint16_t rx_errors() const { return rx_errors_; }
    uint16_t pressure(uint8_t ch) const { return pressure_[ch]; }
    uint16_t servo_us(uint8_t ch) const { return servo_[ch]; }
    uint16_t info_hard_limit() const;  // the lowest per-channel limit (INFO has one field)

private:
    void handle(const uint8_t* frame, size_t n);
    void dispatch(const Message& m);
    void sample();
    void check(uint32_t now);
    void close_valves();
    void disarm();
    void send(const Message& m);
    void send_state(uint16_t seq);
    void send_nack(uint16_t seq, Nack reason);
    void count_error();

    Hal& hal_;
    Config cfg_;
    FrameReader reader_;
    bool hw_reset_;
    bool armed_ = false;
    bool tripped_ = false;
    bool boot_ = true;
    bool watchdog_fired_ = false;
    bool sensor_fault_ = false;
    uint16_t rx_errors_ = 0;
    uint16_t servo_[kMaxChannels] = {};
    uint16_t pressure_[kMaxChannels] = {};
    uint32_t last_valid_us_ = 0;
    uint32_t last_sample_us_ = 0;
};

}  // namespace softpneu
