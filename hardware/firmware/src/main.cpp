// softpneu rig firmware for the mbed LPC1768 (Mbed OS 6, bare-metal profile).
//
// The board glue only: PwmOut at 50 Hz per servo, AnalogIn per pressure sensor, BufferedSerial on
// the USB interface chip at 921600 baud, the hardware watchdog kicked from the main loop, the
// HW_RESET flag from the reset reason. Everything the host sees (protocol, boot-safe state,
// communication watchdog, over-pressure trip) is the portable core in ../core (host-tested).
// Configuration: mbed_app.json ("config"), pins below. See ../README.md.
#include "mbed.h"

#include "../core/device.h"

using namespace softpneu;

namespace {


constexpr uint8_t kChannels = MBED_CONF_APP_CHANNELS;
static_assert(kChannels >= 1 && kChannels <= 3, "the LPC1768 pin map below has three servo/sensor channels");

// Pin map (LPC1768 DIP pins): servo signal on the PWM1 pins, sensor amplifier outputs on the ADC pins.
const PinName kServoPins[3] = {p21, p22, p23};
const PinName kSensorPins[3] = {p15, p16, p17};

// Device time: microseconds since boot. Timer::elapsed_time is 64 bit; the core wants a wrapping u32.
mbed::Timer g_clock;

class Board final : public Hal {
public:
    Board()
        : serial_(USBTX, USBRX, MBED_CONF_APP_BAUD),
          pwm_{mbed::PwmOut(kServoPins[0]), mbed::PwmOut(kServoPins[1]), mbed::PwmOut(kServoPins[2])},
          adc_{mbed::AnalogIn(kSensorPins[0]), mbed::AnalogIn(kSensorPins[1]), mbed::AnalogIn(kSensorPins[2])} {
        serial_.set_blocking(false);
        // the LPC1768 has one PWM period for all its PWM pins: 20 ms (50 Hz) for every servo
        for (uint8_t ch = 0; ch < kChannels; ++ch) pwm_[ch].period_us(20000);
    }

    void servo_write_us(uint8_t ch, uint16_t us) override {
        if (ch < kChannels) pwm_[ch].pulsewidth_us(us);
    }
    uint16_t adc_read(uint8_t ch) override { return ch < kChannels ? adc_[ch].read_u16() : 0; }
    uint32_t now_us() override { return static_cast<uint32_t>(g_clock.elapsed_time().count()); }
    void tx(const uint8_t* data, size_t n) override {
        // answers are short (<= 64 bytes) and the TX buffer holds several: this loop rarely spins
        size_t done = 0;
        for (int tries = 0; done < n && tries < 10000; ++tries) {
            const ssize_t k = serial_.write(data + done, n - done);
            if (k > 0) done += static_cast<size_t>(k);
        }
    }
    ssize_t read(uint8_t* buf, size_t n) { return serial_.read(buf, n); }

private:
    mbed::BufferedSerial serial_;
    mbed::PwmOut pwm_[3];
    mbed::AnalogIn adc_[3];
};

bool last_reset_was_watchdog() {
#if DEVICE_RESET_REASON
    return mbed::ResetReason::get() == RESET_REASON_WATCHDOG;
#elif defined(TARGET_LPC1768)
    const bool wdt = (LPC_SC->RSID & (1u << 2)) != 0;  // RSID.WDTR
    LPC_SC->RSID = 0xF;                                 // write ones to clear for the next boot
    return wdt;
#else
    return false;
#endif
}

Config make_config() {
    Config c;
    c.channels = kChannels;
    c.servo_min_us = MBED_CONF_APP_SERVO_MIN_US;
    c.servo_max_us = MBED_CONF_APP_SERVO_MAX_US;
    c.servo_closed_us = MBED_CONF_APP_SERVO_CLOSED_US;
    c.watchdog_ms = MBED_CONF_APP_WATCHDOG_MS;
    const uint16_t limits[3] = {MBED_CONF_APP_HARD_LIMIT_COUNTS_1, MBED_CONF_APP_HARD_LIMIT_COUNTS_2,
                                MBED_CONF_APP_HARD_LIMIT_COUNTS_3};
    for (uint8_t ch = 0; ch < 3; ++ch) c.hard_limit_counts[ch] = limits[ch];
    c.adc_samples = MBED_CONF_APP_ADC_SAMPLES;
    c.sample_period_us = MBED_CONF_APP_SAMPLE_PERIOD_US;
    c.board_id = static_cast<uint32_t>(MBED_CONF_APP_BOARD_ID);
    return c;
}

}  // namespace

int main() {
    g_clock.start();
    const bool hw_reset = last_reset_was_watchdog();
    // servos to the closed pulse before anything else: the valves are shut from the first period on
    static Board board;
    const Config cfg = make_config();
    if (check_config(cfg) != nullptr) {
        // a configuration error is a build error in practice; stay safe and blink LED1 forever
        mbed::DigitalOut led(LED1);
        for (uint8_t ch = 0; ch < kChannels; ++ch) board.servo_write_us(ch, cfg.servo_min_us);
        for (;;) {
            led = !led;
            wait_us(200000);
        }
    }
    static Device device(board, cfg, hw_reset);
    device.begin();

    mbed::Watchdog& hw_watchdog = mbed::Watchdog::get_instance();
    hw_watchdog.start(MBED_CONF_APP_HW_WATCHDOG_MS);

    uint8_t buf[64];
    for (;;) {
        const ssize_t n = board.read(buf, sizeof buf);  // non-blocking: -EAGAIN when empty
        if (n > 0) device.rx(buf, static_cast<size_t>(n));
        device.poll();
        // kicked only from here: a stuck loop (or a stuck ISR) resets the board into the safe state
        hw_watchdog.kick();
    }
}
