// dacoop robot firmware for Arduino: the portable core (dacoop_robot.c and dacoop_robot.h,
// copied next to this file, see firmware/README.md) on a differential drive with one
// PWM + direction motor driver per wheel. The serial protocol is docs/protocol.md.

#include "dacoop_robot.h"

const uint8_t ROBOT_ID = 1;                 // this robot's protocol id, 0..254 (the lab's robot_id)
const unsigned long BAUD = 115200;
const unsigned long CONTROL_PERIOD_MS = 5;  // the reference robot's control step
const uint8_t LEFT_PWM_PIN = 5, LEFT_DIR_PIN = 4;
const uint8_t RIGHT_PWM_PIN = 6, RIGHT_DIR_PIN = 7;

static dr_robot robot;
static unsigned long last_tick_ms;

// The measured heading, rad, in the world frame of the tracking system (counter-clockwise
// from +x). The user's IMU read goes here: the IMU's yaw in rad, counter-clockwise positive,
// plus the world heading of the IMU's zero (for an IMU that starts at zero, the heading the
// robot faces at power-up). This stub reports a robot that never turns.
static float read_heading_rad() { return 0.0f; }

// The measured turn rate, rad/s, counter-clockwise positive: the IMU's gyro z reading goes here.
static float read_turn_rate_radps() { return 0.0f; }

// The battery voltage, V, for Telemetry: the analogRead() of the battery's divider goes here.
static float read_battery_v() { return 7.4f; }

// Open loop: duty proportional to the wheel speed, full duty at the wheel speed cap.
static void drive_wheel(uint8_t pwm_pin, uint8_t dir_pin, float speed_mps) {
    float duty = constrain(fabs(speed_mps) / robot.params.max_wheel_speed_mps, 0.0f, 1.0f);
    digitalWrite(dir_pin, speed_mps >= 0.0f ? HIGH : LOW);
    analogWrite(pwm_pin, (int)(duty * 255.0f + 0.5f));
}

void setup() {
    Serial.begin(BAUD);
    pinMode(LEFT_DIR_PIN, OUTPUT);
    pinMode(RIGHT_DIR_PIN, OUTPUT);
    dr_init(&robot, ROBOT_ID, read_heading_rad());
    last_tick_ms = millis();
}

void loop() {
    while (Serial.available() > 0)
        dr_feed(&robot, (uint8_t)Serial.read());
    unsigned long now = millis();
    if (now - last_tick_ms >= CONTROL_PERIOD_MS) {
        robot.battery_v = read_battery_v();
        dr_tick(&robot, (now - last_tick_ms) * 1e-3f, read_heading_rad(), read_turn_rate_radps());
        last_tick_ms = now;
    }
    // Every pass, not only after a tick: a Stop or EStop reaches the wheels at once.
    drive_wheel(LEFT_PWM_PIN, LEFT_DIR_PIN, robot.wheel_left_mps);
    drive_wheel(RIGHT_PWM_PIN, RIGHT_DIR_PIN, robot.wheel_right_mps);
    uint8_t frame[DR_TELEMETRY_FRAME_BYTES];
    while (dr_take_telemetry(&robot, frame) > 0)
        Serial.write(frame, sizeof frame);
}
