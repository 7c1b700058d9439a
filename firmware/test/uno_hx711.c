/* uno_hx711.c - the floorloc firmware on an emulated Arduino Uno (simavr), with simulated HX711 chips on its
 * pins and its UART on a pseudo-terminal.
 *
 *   uno_hx711 FIRMWARE.elf|.hex SCRIPT
 *
 * SCRIPT (one statement a line, '#' starts a comment; times in seconds of board time, counts raw):
 *   chip <i> dout <pin> sck <pin> sps <rate> phase <ms>    a chip on Arduino pins (D0-D13, A0-A5 = 14-19)
 *   <t> <i> level <counts> [<noise>]   from t on, chip i converts counts + uniform integer noise in
 *                                      [-noise, noise] (clamped to the HX711's rails: a saturated chip)
 *   <t> <i> stop                       from t on, chip i converts no more (DOUT stays high)
 *   <t> <i> start                      ... and from t on again
 *
 * The HX711's two-wire protocol as the datasheet gives it: DOUT goes low when a conversion is ready; each
 * SCK pulse shifts out one bit, MSB first, valid on the rising edge; the 25th pulse pulls DOUT high again and
 * selects channel A, gain 128 for the next conversion (26: B/32, 27: A/64); SCK high for more than 60 us
 * powers the chip down (DOUT high), and SCK low again wakes it, its first conversion one settling time
 * (50 ms at 80 SPS) later.  Each chip converts on its own clock (rate, phase).
 *
 * stdout: first "pty <path>" (the emulated UART: the board's bytes come out there, the host's go in), then a
 * line per "stats" command.  stdin takes commands, one a line:
 *   go      start the emulation (the board boots: nothing runs before, so a host can open the pty first)
 *   reset   reset the ATmega328P (the firmware restarts; the chips keep converting)
 *   stats   print "stats ms=<board ms> chip<i>=<conversions>/<reads>/<missed>/<bad reads>/<powerdowns> ..."
 *   quit    exit
 * The emulation runs as fast as it can, and pauses while the host leaves more than OUT_HIGH bytes unread.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_hex.h>
#include <sim_irq.h>
#include <sim_time.h>

#define F_CPU 16000000UL
#define MAX_CHIPS 16
#define MAX_EVENTS 256
#define POWER_DOWN_US 60
#define SETTLING_US 50000
#define POLL_CYCLES 16000 /* look at the pty and stdin every 1 ms of board time */
#define OUT_HIGH 2048     /* bytes the host may leave unread before the board is paused */
#define COUNT_MAX 8388607
#define COUNT_MIN (-8388608)

typedef struct event {
  double t;
  int chip;
  enum { LEVEL, STOP, START } what;
  long level, noise;
} event_t;

typedef struct chip {
  int index, used;
  int dout_pin, sck_pin;
  double sps, phase_ms;
  avr_irq_t *dout_irq, *sck_irq;
  /* the chip's state */
  int ready;         /* DOUT low: a conversion waits */
  int pulses;        /* SCK pulses since DOUT went low */
  int sck_high;
  int powered_down;
  int pending;       /* a conversion completed during a read: it goes out after the 25th pulse */
  uint32_t data, next_data;
  long level, noise;
  int stopped;
  uint64_t conversion; /* conversions so far (the clock's tick count) */
  uint32_t lcg;
  avr_cycle_count_t start_cycle; /* when conversions (re)started */
  /* what happened */
  unsigned long conversions, reads, missed, bad_reads, powerdowns;
} chip_t;

static avr_t *avr;
static chip_t chips[MAX_CHIPS];
static event_t events[MAX_EVENTS];
static int n_events;
static int pty_master = -1;
static int xoff = 0;
static uint8_t in_buf[4096];
static size_t in_len = 0;
static uint8_t out_buf[1 << 16];
static size_t out_len = 0;

static void die(const char *what) {
  fprintf(stderr, "uno_hx711: %s\n", what);
  exit(2);
}

/* ---------------------------------------------------------------- Arduino pins -> simavr ports */
static avr_irq_t *pin_irq(int pin) {
  char port;
  int bit;
  if (pin >= 0 && pin <= 7) {
    port = 'D';
    bit = pin;
  } else if (pin >= 8 && pin <= 13) {
    port = 'B';
    bit = pin - 8;
  } else if (pin >= 14 && pin <= 19) {
    port = 'C';
    bit = pin - 14;
  } else {
    die("a pin is 0-19 (D0-D13, A0-A5)");
    return NULL;
  }
  return avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit);
}

/* ---------------------------------------------------------------- the load script */
static double board_seconds(void) { return (double)avr->cycle / F_CPU; }

static void apply_events(chip_t *c, double t) {
  /* the script's state of chip c at time t: the last level and stop/start before t */
  c->stopped = 0;
  for (int i = 0; i < n_events; i++) {
    event_t *e = &events[i];
    if (e->chip != c->index || e->t > t) continue;
    if (e->what == LEVEL) {
      c->level = e->level;
      c->noise = e->noise;
    } else {
      c->stopped = e->what == STOP;
    }
  }
}

static uint32_t next_value(chip_t *c) {
  long v = c->level;
  if (c->noise > 0) {
    c->lcg = c->lcg * 1664525u + 1013904223u;
    v += (long)((c->lcg >> 8) % (uint32_t)(2 * c->noise + 1)) - c->noise;
  }
  if (v > COUNT_MAX) v = COUNT_MAX;
  if (v < COUNT_MIN) v = COUNT_MIN;
  return (uint32_t)v & 0xFFFFFFu;
}

/* ---------------------------------------------------------------- the HX711 */
/* A chip drives its DOUT pin.  simavr 1.6 lets an input's internal pull-up (PORT bit set: INPUT_PULLUP) win
 * over a level raised on the pin at every write to the port, so the level is also set as the port's
 * "external" value, which wins over the pull-up. */
static avr_ioport_external_t externals[3] = {{.name = 'B'}, {.name = 'C'}, {.name = 'D'}};

static avr_ioport_external_t *external_of(int pin, uint8_t *bit) {
  if (pin <= 7) {
    *bit = 1u << pin;
    return &externals[2];
  }
  if (pin <= 13) {
    *bit = 1u << (pin - 8);
    return &externals[0];
  }
  *bit = 1u << (pin - 14);
  return &externals[1];
}

static void set_dout(chip_t *c, int level) {
  uint8_t bit;
  avr_ioport_external_t *e = external_of(c->dout_pin, &bit);
  e->mask |= bit;
  e->value = level ? (e->value | bit) : (e->value & ~bit);
  avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(e->name), e);
  avr_raise_irq(c->dout_irq, level);
}

static avr_cycle_count_t cycles_of(double seconds) { return (avr_cycle_count_t)(seconds * F_CPU + 0.5); }

static avr_cycle_count_t conversion_cycle(chip_t *c, uint64_t k) {
  /* the k-th conversion's end since conversions (re)started: its own oscillator, from its phase */
  return c->start_cycle + cycles_of(c->phase_ms / 1000.0 + (double)k / c->sps);
}

static avr_cycle_count_t on_conversion(avr_t *a, avr_cycle_count_t when, void *param);

static void schedule_conversion(chip_t *c) {
  avr_cycle_count_t at = conversion_cycle(c, c->conversion);
  avr_cycle_count_t now = avr->cycle;
  avr_cycle_timer_register(avr, at > now ? at - now : 1, on_conversion, c);
}

static avr_cycle_count_t on_conversion(avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a;
  (void)when;
  chip_t *c = param;
  c->conversion++;
  schedule_conversion(c);
  if (c->powered_down) return 0;
  apply_events(c, board_seconds());
  if (c->stopped) return 0;
  c->conversions++;
  uint32_t value = next_value(c);
  if (c->pulses > 0 && c->pulses < 25) {  /* being read: the new value waits for the end of the read */
    c->pending = 1;
    c->next_data = value;
    return 0;
  }
  if (c->ready) c->missed++;  /* the previous conversion was never read */
  if (c->pulses != 0 && c->pulses != 25) c->bad_reads++;
  c->data = value;
  c->ready = 1;
  c->pulses = 0;
  set_dout(c, 0);
  return 0;
}

static avr_cycle_count_t on_power_down(avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a;
  (void)when;
  chip_t *c = param;
  if (c->sck_high && !c->powered_down) {
    c->powered_down = 1;
    c->powerdowns++;
    c->ready = 0;
    c->pending = 0;
    c->pulses = 0;
    set_dout(c, 1);
  }
  return 0;
}

static void on_sck(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  chip_t *c = param;
  int high = value != 0;
  if (high == c->sck_high) return;
  c->sck_high = high;
  if (high) {
    avr_cycle_timer_register_usec(avr, POWER_DOWN_US, on_power_down, c);
    if (c->powered_down) return;
    c->pulses++;
    if (c->pulses <= 24) {
      if (!c->ready) c->bad_reads++;  /* clocked while no conversion was ready: shifts out garbage */
      set_dout(c, (c->data >> (24 - c->pulses)) & 1);
    } else if (c->pulses == 25) {
      c->reads++;
      c->ready = 0;
      set_dout(c, 1);
    } else {
      c->bad_reads++;  /* 26 or 27 pulses: channel B or gain 64 for the next conversion */
    }
  } else {
    avr_cycle_timer_cancel(avr, on_power_down, c);
    if (c->powered_down) {  /* wakes up: reset, first conversion after the settling time */
      c->powered_down = 0;
      c->conversion = 0;
      c->start_cycle = avr->cycle + cycles_of(SETTLING_US / 1e6) - cycles_of(c->phase_ms / 1000.0);
      avr_cycle_timer_cancel(avr, on_conversion, c);
      schedule_conversion(c);
      return;
    }
    if (c->pulses == 25 && c->pending) {
      c->pending = 0;
      c->data = c->next_data;
      c->ready = 1;
      c->pulses = 0;
      set_dout(c, 0);
    }
  }
}

/* ---------------------------------------------------------------- the UART on a pty */
static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  if (out_len < sizeof(out_buf)) out_buf[out_len++] = (uint8_t)value;
}

static void feed_uart(void) {
  avr_irq_t *input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  size_t i = 0;
  while (!xoff && i < in_len) avr_raise_irq(input, in_buf[i++]);
  memmove(in_buf, in_buf + i, in_len - i);
  in_len -= i;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)value;
  (void)param;
  xoff = 0;
  feed_uart();
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)value;
  (void)param;
  xoff = 1;
}

static void flush_out(void) {
  while (out_len > 0) {
    ssize_t n = write(pty_master, out_buf, out_len);
    if (n <= 0) return; /* EAGAIN: the host has not read; EIO: nobody has the pty open */
    memmove(out_buf, out_buf + n, out_len - (size_t)n);
    out_len -= (size_t)n;
  }
}

static void read_in(void) {
  if (in_len >= sizeof(in_buf)) return;
  ssize_t n = read(pty_master, in_buf + in_len, sizeof(in_buf) - in_len);
  if (n > 0) in_len += (size_t)n;
}

/* ---------------------------------------------------------------- setup */
static void parse_script(const char *path) {
  FILE *f = fopen(path, "r");
  if (!f) die("cannot open the script");
  char line[256];
  while (fgets(line, sizeof line, f)) {
    char *hash = strchr(line, '#');
    if (hash) *hash = '\0';
    int i, dout, sck;
    double sps, phase, t;
    long level, noise = 0;
    char what[16];
    if (sscanf(line, " chip %d dout %d sck %d sps %lf phase %lf", &i, &dout, &sck, &sps, &phase) == 5) {
      if (i < 0 || i >= MAX_CHIPS || sps <= 0) die("bad chip line");
      chips[i] = (chip_t){.index = i, .used = 1, .dout_pin = dout, .sck_pin = sck, .sps = sps, .phase_ms = phase,
                          .lcg = 12345u + 7919u * (uint32_t)i};
    } else if (sscanf(line, " %lf %d %15s", &t, &i, what) == 3) {
      if (i < 0 || i >= MAX_CHIPS || n_events >= MAX_EVENTS) die("bad event line");
      event_t e = {.t = t, .chip = i};
      if (strcmp(what, "level") == 0) {
        if (sscanf(line, " %*f %*d level %ld %ld", &level, &noise) < 1) die("bad level line");
        e.what = LEVEL;
        e.level = level;
        e.noise = noise;
      } else if (strcmp(what, "stop") == 0) {
        e.what = STOP;
      } else if (strcmp(what, "start") == 0) {
        e.what = START;
      } else {
        die("an event is level, stop or start");
      }
      events[n_events++] = e;
    } else {
      for (char *p = line; *p; p++)
        if (*p != ' ' && *p != '\t' && *p != '\n' && *p != '\r') die("a script line is neither chip nor event");
    }
  }
  fclose(f);
}

static void load_firmware(const char *path) {
  size_t len = strlen(path);
  if (len > 4 && strcmp(path + len - 4, ".hex") == 0) {
    uint32_t size = 0, start = 0;
    uint8_t *data = read_ihex_file(path, &size, &start);
    if (!data || size > avr->flashend + 1) die("cannot read the .hex file");
    memcpy(avr->flash + start, data, size);
    free(data);
    avr->codeend = avr->flashend;
    avr->pc = 0;
  } else {
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(path, &fw) != 0) die("cannot read the .elf file");
    avr_load_firmware(avr, &fw);
  }
  avr->frequency = F_CPU;
}

static void connect_chips(void) {
  for (int i = 0; i < MAX_CHIPS; i++) {
    chip_t *c = &chips[i];
    if (!c->used) continue;
    c->dout_irq = pin_irq(c->dout_pin);
    c->sck_irq = pin_irq(c->sck_pin);
    avr_irq_register_notify(c->sck_irq, on_sck, c);
    set_dout(c, 1);
    c->start_cycle = 0;
    schedule_conversion(c);
  }
}

static void print_stats(void) {
  printf("stats ms=%llu", (unsigned long long)(avr->cycle / (F_CPU / 1000)));
  for (int i = 0; i < MAX_CHIPS; i++) {
    chip_t *c = &chips[i];
    if (c->used)
      printf(" chip%d=%lu/%lu/%lu/%lu/%lu", i, c->conversions, c->reads, c->missed, c->bad_reads, c->powerdowns);
  }
  printf("\n");
  fflush(stdout);
}

/* one command from stdin -> 0 to go on, 1 to quit */
static int command(const char *text, int *running) {
  if (strcmp(text, "go") == 0) {
    *running = 1;
  } else if (strcmp(text, "reset") == 0) {
    /* simavr's reset clears the I/O registers and every cycle timer: the chips' clocks go on as they were.
     * SCK floats low while the pins are inputs; a read cut off by the reset is abandoned (the chip keeps
     * its conversion, DOUT low, or the one that completed meanwhile). */
    avr_reset(avr);
    for (int i = 0; i < MAX_CHIPS; i++) {
      chip_t *c = &chips[i];
      if (!c->used) continue;
      c->sck_high = 0;
      if (c->pulses > 0 && c->pulses < 25) {
        c->ready = 1;
        if (c->pending) c->data = c->next_data;
      }
      c->pending = 0;
      c->pulses = 0;
      schedule_conversion(c);
      int level = c->ready && !c->powered_down ? 0 : 1;
      set_dout(c, !level); /* raised twice: simavr passes on only a change, and the PIN register was cleared */
      set_dout(c, level);
    }
  } else if (strcmp(text, "stats") == 0) {
    print_stats();
  } else if (strcmp(text, "quit") == 0) {
    return 1;
  } else if (text[0]) {
    fprintf(stderr, "uno_hx711: unknown command %s\n", text);
  }
  return 0;
}

int main(int argc, char **argv) {
  if (argc != 3) {
    fprintf(stderr, "usage: uno_hx711 FIRMWARE.elf|.hex SCRIPT\n");
    return 2;
  }
  avr = avr_make_mcu_by_name("atmega328p");
  if (!avr) die("simavr has no atmega328p");
  avr_init(avr);
  avr->log = LOG_ERROR;
  load_firmware(argv[1]);
  parse_script(argv[2]);

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_xon, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_xoff, NULL);
  connect_chips();

  int slave;
  char name[256];
  if (openpty(&pty_master, &slave, name, NULL, NULL) != 0) die("cannot open a pty");
  struct termios tio;
  tcgetattr(slave, &tio);
  cfmakeraw(&tio);
  tcsetattr(slave, TCSANOW, &tio); /* the slave stays open here, so writes never fail while a host re-opens */
  fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
  fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
  printf("pty %s\n", name);
  fflush(stdout);

  char cmd[64];
  size_t cmd_len = 0;
  int running = 0;
  for (;;) {
    /* the host side: stdin commands, the pty's both directions */
    struct pollfd fds[2] = {{.fd = STDIN_FILENO, .events = POLLIN}, {.fd = pty_master, .events = POLLIN}};
    if (out_len > 0) fds[1].events |= POLLOUT;
    int paused = !running || out_len > OUT_HIGH;
    poll(fds, 2, paused ? 10 : 0);
    if (fds[0].revents & (POLLIN | POLLHUP)) {
      char ch;
      ssize_t n;
      while ((n = read(STDIN_FILENO, &ch, 1)) == 1) {
        if (ch == '\n') {
          cmd[cmd_len] = '\0';
          cmd_len = 0;
          if (command(cmd, &running)) return 0;
        } else if (cmd_len + 1 < sizeof cmd) {
          cmd[cmd_len++] = ch;
        }
      }
      if (n == 0) return 0; /* stdin closed: the test is gone */
    }
    if (fds[1].revents & POLLIN) read_in();
    flush_out();
    if (!running || out_len > OUT_HIGH) continue;
    feed_uart();
    avr_cycle_count_t until = avr->cycle + POLL_CYCLES;
    while (avr->cycle < until) {
      int state = avr_run(avr);
      if (state == cpu_Done || state == cpu_Crashed) die("the AVR stopped (crashed)");
    }
  }
}
