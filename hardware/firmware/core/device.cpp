#include "device.h"

namespace softpneu {

const char* check_config(const Config& c) {
    if (c.channels < 1 || c.channels > kMaxChannels) return "channels must be 1..4";
    if (c.servo_min_us >= c.servo_max_us) return "servo_min_us must be below servo_max_us";
    if (c.servo_closed_us < c.servo_min_us || c.servo_closed_us > c.servo_max_us)
        return "servo_closed_us must be inside [servo_min_us, servo_max_us]";
    if (c.watchdog_ms == 0) return "watchdog_ms must be positive";
    if (c.adc_samples < 1 || c.adc_samples > kMaxAdcSamples || c.adc_samples % 2 == 0)
        return "adc_samples must be odd, 1..15";
    if (c.sensor_low_counts >= c.sensor_high_counts) return "sensor_low_counts must be below sensor_high_counts";
    for (uint8_t i = 0; i < c.channels; ++i)
        if (c.hard_limit_counts[i] <= c.sensor_low_counts) return "hard_limit_counts must exceed sensor_low_counts";
    return nullptr;
}

Device::Device(Hal& hal, const Config& cfg, bool hw_reset) : hal_(hal), cfg_(cfg), hw_reset_(hw_reset) {
    for (uint8_t i = 0; i < kMaxChannels; ++i) servo_[i] = cfg_.servo_closed_us;
}

void Device::begin() {
    armed_ = false;
    tripped_ = false;
    boot_ = true;
    watchdog_fired_ = false;
    sensor_fault_ = false;
    rx_errors_ = 0;
    close_valves();
    const uint32_t now = hal_.now_us();
    last_valid_us_ = now;
    last_sample_us_ = now;
    sample();
    check(now);
}

uint16_t Device::flags() const {
    uint16_t f = 0;
    if (armed_) f |= flag::kArmed;
    if (watchdog_fired_) f |= flag::kWatchdog;
    if (tripped_) f |= flag::kOverpressure;
    if (boot_) f |= flag::kBoot;
    if (hw_reset_) f |= flag::kHwReset;
    if (sensor_fault_) f |= flag::kSensorFault;
    return f;
}

uint16_t Device::info_hard_limit() const {
    uint16_t lo = 0xFFFF;
    for (uint8_t i = 0; i < cfg_.channels; ++i)
        if (cfg_.hard_limit_counts[i] < lo) lo = cfg_.hard_limit_counts[i];
    return lo;
}

void Device::close_valves() {
    for (uint8_t i = 0; i < cfg_.channels; ++i) {
        servo_[i] = cfg_.servo_closed_us;
        hal_.servo_write_us(i, servo_[i]);
    }
}

void Device::disarm() {
    armed_ = false;
    close_valves();
}

void Device::sample() {
    // median of several samples: one spike (a noisy ADC read) neither trips nor hides a trip
    for (uint8_t ch = 0; ch < cfg_.channels; ++ch) {
        uint16_t s[kMaxAdcSamples];
        const uint8_t n = cfg_.adc_samples;
        for (uint8_t k = 0; k < n; ++k) {
            const uint16_t v = hal_.adc_read(ch);
            uint8_t j = k;
            for (; j > 0 && s[j - 1] > v; --j) s[j] = s[j - 1];
            s[j] = v;
        }
        pressure_[ch] = s[n / 2];
    }
}

void Device::check(uint32_t now) {
    bool high = false;
    bool fault = false;
    for (uint8_t ch = 0; ch < cfg_.channels; ++ch) {
        if (pressure_[ch] >= cfg_.hard_limit_counts[ch]) high = true;
        if (pressure_[ch] <= cfg_.sensor_low_counts || pressure_[ch] >= cfg_.sensor_high_counts) fault = true;
    }
    if (high) {
        tripped_ = true;  // latched until CLEAR_FAULT below the limit
        disarm();
    }
    sensor_fault_ = fault;
    if (fault) disarm();  // the over-pressure trip cannot see a dead sensor
    // unsigned difference: correct across the 2^32 us wrap of the clock
    if (armed_ && static_cast<uint32_t>(now - last_valid_us_) >= static_cast<uint32_t>(cfg_.watchdog_ms) * 1000u) {
        watchdog_fired_ = true;
        disarm();
    }
}

void Device::poll() {
    const uint32_t now = hal_.now_us();
    if (static_cast<uint32_t>(now - last_sample_us_) >= cfg_.sample_period_us) {
        last_sample_us_ = now;
        sample();
    }
    check(now);
}

void Device::rx(const uint8_t* data, size_t n) {
    for (size_t i = 0; i < n; ++i) {
        if (!reader_.push(data[i])) continue;
        if (reader_.overflowed()) {
            count_error();
            continue;
        }
        handle(reader_.frame(), reader_.size());
    }
}

void Device::count_error() {
    if (rx_errors_ < 0xFFFF) ++rx_errors_;
}

void Device::handle(const uint8_t* frame, size_t n) {
    Message m;
    bool seq_ok = false;
    const FrameError e = decode(frame, n, &m, &seq_ok);
    if (e != FrameError::Ok) {
        count_error();  // never acted on
        // CRC intact: tell the host why (it need not wait for a timeout); otherwise stay silent
        if (seq_ok && e == FrameError::Type) send_nack(m.seq, Nack::Type);
        if (seq_ok && e == FrameError::Length) send_nack(m.seq, Nack::Length);
        if (seq_ok && e == FrameError::Value) send_nack(m.seq, Nack::Range);
        return;
    }
    // a frame that arrives after a silence longer than the watchdog finds the device disarmed
    check(hal_.now_us());
    last_valid_us_ = hal_.now_us();
    dispatch(m);
}

void Device::dispatch(const Message& m) {
    switch (m.type) {
        case MsgType::Hello: {
            if (m.protocol != kProtocolVersion) {
                send_nack(m.seq, Nack::Version);
                return;
            }
            Message r;
            r.type = MsgType::Info;
            r.seq = m.seq;
            r.protocol = kProtocolVersion;
            r.firmware[0] = kFirmwareMajor;
            r.firmware[1] = kFirmwareMinor;
            r.firmware[2] = kFirmwarePatch;
            r.board_id = cfg_.board_id;
            r.watchdog_ms = cfg_.watchdog_ms;
            r.channels = cfg_.channels;
            r.servo_min_us = cfg_.servo_min_us;
            r.servo_max_us = cfg_.servo_max_us;
            r.hard_limit_counts = info_hard_limit();
            send(r);
            return;
        }
        case MsgType::Arm:
            if (tripped_ || sensor_fault_) {
                send_nack(m.seq, Nack::Tripped);
                return;
            }
            armed_ = true;
            boot_ = false;
            watchdog_fired_ = false;
            send_state(m.seq);
            return;
        case MsgType::Disarm:
            disarm();
            send_state(m.seq);
            return;
        case MsgType::ClearFault:
            if (tripped_) {
                for (uint8_t ch = 0; ch < cfg_.channels; ++ch) {
                    if (pressure_[ch] >= cfg_.hard_limit_counts[ch]) {
                        send_nack(m.seq, Nack::StillHigh);
                        return;
                    }
                }
                tripped_ = false;
            }
            send_state(m.seq);
            return;
        case MsgType::Command:
            if (!armed_) {
                send_nack(m.seq, Nack::NotArmed);
                return;
            }
            if (m.channels != cfg_.channels) {
                send_nack(m.seq, Nack::Range);
                return;
            }
            for (uint8_t ch = 0; ch < m.channels; ++ch) {
                if (m.servo_us[ch] < cfg_.servo_min_us || m.servo_us[ch] > cfg_.servo_max_us) {
                    send_nack(m.seq, Nack::Range);
                    return;
                }
            }
            for (uint8_t ch = 0; ch < m.channels; ++ch) {
                servo_[ch] = m.servo_us[ch];
                hal_.servo_write_us(ch, servo_[ch]);
            }
            send_state(m.seq);
            return;
        default:  // INFO, STATE, NACK: the device's own messages
            send_nack(m.seq, Nack::Type);
            return;
    }
}

void Device::send(const Message& m) {
    uint8_t buf[kMaxFrame];
    const size_t n = encode(m, buf, sizeof buf);
    if (n > 0) hal_.tx(buf, n);
}

void Device::send_state(uint16_t seq) {
    Message r;
    r.type = MsgType::State;
    r.seq = seq;
    r.t_us = hal_.now_us();
    r.flags = flags();
    r.rx_errors = rx_errors_;
    r.channels = cfg_.channels;
    for (uint8_t ch = 0; ch < cfg_.channels; ++ch) {
        r.pressure[ch] = pressure_[ch];
        r.servo_us[ch] = servo_[ch];
    }
    send(r);
}

void Device::send_nack(uint16_t seq, Nack reason) {
    Message r;
    r.type = MsgType::Nack;
    r.seq = seq;
    r.reason = static_cast<uint8_t>(reason);
    send(r);
}

}  // namespace softpneu
