/*
  foot_pedals.ino - the teleoperation's dual foot pedal on an Arduino Nano.

  Motion passes only while BOTH pedals are pressed. This sketch debounces two RS foot
  switches and reports the combined state to the host over the Nano's USB serial port.

  Wiring (each pedal uses its normally-open contact; no resistors, the internal pull-ups
  are used):
      pedal A: one wire to D2, the other to GND
      pedal B: one wire to D3, the other to GND
  A pin reads LOW while its pedal is pressed and HIGH while it is released, so a broken or
  unplugged pedal cable reads as released. (Do not use the normally-closed contact: a cut
  cable would then read as pressed.)

  Protocol: 115200 baud, 8N1. Only these two ASCII lines are ever sent:
      "1\n"  both pedals pressed (each stable for DEBOUNCE_MS)
      "0\n"  at least one pedal released
  A line is sent every PERIOD_MS (20 Hz) and at once whenever the combined state changes.
  The host (uadt_drake.drivers.pedal_serial) treats anything else, and silence longer than
  0.1 s, as released, and ignores the first 1.5 s after it opens the port (opening the port
  resets the Nano and its bootloader runs first).

  Timing uses millis() only (no delay()); unsigned subtraction keeps it correct across the
  ~49.7-day millis() wrap-around.
*/

const uint8_t PEDAL_PINS[2] = {2, 3};
const unsigned long DEBOUNCE_MS = 50;   // as Arduino's Debounce example
const unsigned long PERIOD_MS = 50;     // 20 Hz heartbeat
const unsigned long BAUD = 115200;

struct Pedal {
  uint8_t pin;
  bool reading;               // last raw reading (true = pressed)
  bool pressed;               // debounced state
  unsigned long changed_ms;   // when the raw reading last changed
};

Pedal pedals[2];
bool sentPressed = false;
unsigned long sentMs = 0;

bool readPressed(uint8_t pin) {
  return digitalRead(pin) == LOW;
}

void updatePedal(Pedal &pedal, unsigned long now) {
  bool reading = readPressed(pedal.pin);
  if (reading != pedal.reading) {
    pedal.reading = reading;          // bouncing or a new state: restart the clock
    pedal.changed_ms = now;
  } else if (reading != pedal.pressed && now - pedal.changed_ms >= DEBOUNCE_MS) {
    pedal.pressed = reading;          // stable for DEBOUNCE_MS: accept it
  }
}

void send(bool bothPressed, unsigned long now) {
  Serial.print(bothPressed ? "1\n" : "0\n");
  sentPressed = bothPressed;
  sentMs = now;
}

void setup() {
  Serial.begin(BAUD);
  unsigned long now = millis();
  for (uint8_t i = 0; i < 2; ++i) {
    pinMode(PEDAL_PINS[i], INPUT_PULLUP);
    pedals[i].pin = PEDAL_PINS[i];
    pedals[i].reading = readPressed(PEDAL_PINS[i]);
    pedals[i].pressed = false;        // start released; a held pedal is accepted after DEBOUNCE_MS
    pedals[i].changed_ms = now;
  }
  send(false, now);
}

void loop() {
  unsigned long now = millis();
  updatePedal(pedals[0], now);
  updatePedal(pedals[1], now);
  bool bothPressed = pedals[0].pressed && pedals[1].pressed;
  if (bothPressed != sentPressed || now - sentMs >= PERIOD_MS) {
    send(bothPressed, now);
  }
}
