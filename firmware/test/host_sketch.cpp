// host_sketch.cpp - floorloc_hx711.ino compiled natively with g++, its Arduino calls mocked (test/Arduino.h):
// its logic (frames, commands, tare, the HX711 bit protocol, timeouts) runs fast and exactly, with no AVR.
//
//   host_sketch RUN_MS [--stop CH@MS] [--cmd MS:TEXT] ...
//
// Four simulated HX711 chips on the sketch's pins convert at 80, 84, 88 and 92 SPS (phases 3, 7, 1, 11 ms);
// chip c's k-th conversion (k from 0) is BASE[c] + (k % 5) * STEP[c] (chip 2 sits on the upper rail).
// --stop CH@MS: chip CH converts no more from MS on.  --cmd MS:TEXT: the host sends TEXT + "\n" at MS.
// stdout: the bytes the sketch writes to Serial.  stderr, at the end, one line per chip:
//   chip <c> conversions <n> reads <n> missed <n> bad <n> max_high_us <us> high_with_interrupts <n>
// (bad: reads without 25 pulses, or clocked while not ready; high_with_interrupts: SCK pulses with
// interrupts enabled, which the real chip may see stretched past its 60 us power-down).
#include "Arduino.h"

#include SKETCH

#include <algorithm>
#include <vector>

namespace {

const int N_CHIPS = 4;
const double SPS[N_CHIPS] = {80, 84, 88, 92};
const double PHASE_MS[N_CHIPS] = {3, 7, 1, 11};
const long BASE[N_CHIPS] = {100000, -200000, 8388607, -5000};
const long STEP[N_CHIPS] = {3, -2, 0, 1};
const double BYTE_US = 10e6 / 115200;  // 8N1: ten bits a byte
const unsigned TX_BUFFER = 64;

struct Chip {
  uint8_t dout, sck;
  bool ready = false, sck_high = false;
  int pulses = 0;
  uint32_t data = 0;
  long k = 0;  // conversions so far
  double stop_us = 1e300;
  double high_since = 0;
  long conversions = 0, reads = 0, missed = 0, bad = 0, high_with_interrupts = 0;
  double max_high_us = 0;
};

Chip chips[N_CHIPS];
double now_us = 0;
bool interrupts_on = true;
double tx_done_us = 0;
struct Input {
  double at_us;
  char c;
};
std::vector<Input> input;
size_t input_next = 0;

double next_conversion_us(const Chip &c, int i) { return (PHASE_MS[i] + c.k * 1000.0 / SPS[i]) * 1000.0; }

void advance(double us) {
  now_us += us;
  for (int i = 0; i < N_CHIPS; i++) {
    Chip &c = chips[i];
    while (next_conversion_us(c, i) <= now_us) {
      long v = BASE[i] + (c.k % 5) * STEP[i];
      c.k++;
      if (now_us >= c.stop_us) continue;
      c.conversions++;
      if (c.pulses > 0 && c.pulses < 25) {
        c.bad++;  // a conversion during a read: the simple model just counts it
        continue;
      }
      if (c.ready) c.missed++;
      c.data = (uint32_t)v & 0xFFFFFFu;
      c.ready = true;
      c.pulses = 0;
    }
  }
}

Chip *chip_on(uint8_t pin, bool sck) {
  for (int i = 0; i < N_CHIPS; i++)
    if ((sck ? chips[i].sck : chips[i].dout) == pin) return &chips[i];
  return nullptr;
}

}  // namespace

// ---------------------------------------------------------------- the mocked Arduino calls
unsigned long millis() { return (unsigned long)(now_us / 1000.0); }
void delayMicroseconds(unsigned int us) { advance(us); }
void pinMode(uint8_t, uint8_t) { advance(1); }
void noInterrupts() { interrupts_on = false; }
void interrupts() { interrupts_on = true; }

void digitalWrite(uint8_t pin, uint8_t value) {
  advance(4);  // an AVR digitalWrite takes about 4 us
  Chip *c = chip_on(pin, true);
  if (!c || (value == HIGH) == c->sck_high) return;
  c->sck_high = value == HIGH;
  if (c->sck_high) {
    c->high_since = now_us;
    if (interrupts_on) c->high_with_interrupts++;
    c->pulses++;
    if (c->pulses <= 24 && !c->ready) c->bad++;
    if (c->pulses == 25) {
      c->reads++;
      c->ready = false;
    } else if (c->pulses > 25) {
      c->bad++;
    }
  } else {
    double high = now_us - c->high_since;
    if (high > c->max_high_us) c->max_high_us = high;
  }
}

int digitalRead(uint8_t pin) {
  advance(3);
  Chip *c = chip_on(pin, false);
  if (!c) return HIGH;
  if (c->sck_high && c->pulses >= 1 && c->pulses <= 24) return (c->data >> (24 - c->pulses)) & 1;
  if (c->sck_high && c->pulses == 25) return HIGH;
  return c->ready ? LOW : HIGH;
}

char *ltoa(long value, char *out, int base) {
  (void)base;
  sprintf(out, "%ld", value);
  return out;
}
char *ultoa(unsigned long value, char *out, int base) {
  (void)base;
  sprintf(out, "%lu", value);
  return out;
}
char *utoa(unsigned int value, char *out, int base) {
  (void)base;
  sprintf(out, "%u", value);
  return out;
}

MockSerial Serial;
void MockSerial::begin(unsigned long) {}
size_t MockSerial::write(uint8_t byte) {
  if (tx_done_us - now_us > TX_BUFFER * BYTE_US) advance(tx_done_us - now_us - TX_BUFFER * BYTE_US);  // blocks
  tx_done_us = (tx_done_us > now_us ? tx_done_us : now_us) + BYTE_US;
  fputc(byte, stdout);
  return 1;
}
size_t MockSerial::write(const uint8_t *data, size_t length) {
  for (size_t i = 0; i < length; i++) write(data[i]);
  return length;
}
int MockSerial::available() {
  advance(1);
  int n = 0;
  for (size_t i = input_next; i < input.size() && input[i].at_us <= now_us; i++) n++;
  return n;
}
int MockSerial::read() {
  if (input_next < input.size() && input[input_next].at_us <= now_us) return (uint8_t)input[input_next++].c;
  return -1;
}

// ---------------------------------------------------------------- the run
int main(int argc, char **argv) {
  if (argc < 2) {
    fprintf(stderr, "usage: host_sketch RUN_MS [--stop CH@MS] [--cmd MS:TEXT] ...\n");
    return 2;
  }
  double run_ms = atof(argv[1]);
  for (int i = 0; i < N_CHIPS; i++) {
    chips[i].dout = DOUT_PINS[i];
    chips[i].sck = SCK_PINS[i];
  }
  for (int a = 2; a + 1 < argc; a += 2) {
    if (strcmp(argv[a], "--stop") == 0) {
      int ch = atoi(argv[a + 1]);
      const char *at = strchr(argv[a + 1], '@');
      if (ch < 0 || ch >= N_CHIPS || !at) return 2;
      chips[ch].stop_us = atof(at + 1) * 1000.0;
    } else if (strcmp(argv[a], "--cmd") == 0) {
      const char *colon = strchr(argv[a + 1], ':');
      if (!colon) return 2;
      double at = atof(argv[a + 1]) * 1000.0;
      for (const char *p = colon + 1; *p; p++) input.push_back({at, *p});
      input.push_back({at, '\n'});
    } else {
      return 2;
    }
  }
  std::stable_sort(input.begin(), input.end(), [](const Input &x, const Input &y) { return x.at_us < y.at_us; });
  setup();
  while (now_us < run_ms * 1000.0) {
    loop();
    advance(2);
  }
  fflush(stdout);
  for (int i = 0; i < N_CHIPS; i++) {
    const Chip &c = chips[i];
    fprintf(stderr, "chip %d conversions %ld reads %ld missed %ld bad %ld max_high_us %.1f high_with_interrupts %ld\n", i,
            c.conversions, c.reads, c.missed, c.bad, c.max_high_us, c.high_with_interrupts);
  }
  return 0;
}
