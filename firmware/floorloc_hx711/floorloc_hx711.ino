// floorloc_hx711.ino - N HX711 load-cell amplifiers on an Arduino Uno, streamed to the host in the
// floorloc line protocol, version 2 (docs/protocol.md).  No libraries: the HX711's two-wire protocol is
// bit-banged below.
//
// Board -> host, 115200 baud 8N1, one line each:
//   $B,2,N,SPS*CRC          once at boot
//   $G,seq,ms,fresh,c0,...,cN-1,a0,...,aN-1*CRC   every FRAME_PERIOD_MS: each channel's latest conversion,
//                           then each one's age: ms since it was read (at most 65535)
//   $I,floorloc-hx711,2,N,SPS*CRC   answer to ID
//   $A,START*CRC / $A,STOP*CRC / $A,TARE*CRC
//   $T,o0,...,oN-1*CRC      answer to TARE, after TARE_WINDOW_MS
//   $E,text*CRC             an error
// CRC: CRC-16/CCITT-FALSE of the bytes between '$' and '*', 4 upper-case hex digits.
// Channels are counted from 0, in the lines and in every message, as the host's files count them.
// Host -> board: ID, START, STOP, TARE, each ended by '\n' ('\r' ignored).
//
// The loop never waits for one chip: it polls every chip's DOUT and reads a chip as soon as it is
// ready, so chips with their own oscillators (80-92 Hz each) never hold each other up.

// ---------------------------------------------------------------- configuration
// One HX711 board per channel, each on its own pin pair: channel i (from 0) is DOUT_PINS[i], SCK_PINS[i].
// N is the length of these lists (1 to 16).
// Avoid pins 0 and 1 (the USB serial port).
#if defined(FLOORLOC_DOUT_PINS) && defined(FLOORLOC_SCK_PINS)  // firmware/Makefile's CHANNELS=N sets these
const uint8_t DOUT_PINS[] = {FLOORLOC_DOUT_PINS};
const uint8_t SCK_PINS[] = {FLOORLOC_SCK_PINS};
#else
const uint8_t DOUT_PINS[] = {2, 4, 6, 8};  // HX711 DT (data out)
const uint8_t SCK_PINS[] = {3, 5, 7, 9};   // HX711 SCK (clock)
#endif

// The conversion rate is hardware: each HX711 board's RATE pin (chip pin 15) selects 80 SPS when high
// and 10 SPS when low, and many boards tie it low.  The firmware can neither set nor read it; this
// constant is only reported in the B and I lines and must match the wiring (firmware/README.md).
const uint16_t HX711_SPS = 80;

const unsigned long FRAME_PERIOD_MS = 50;      // one frame (G line) per period (20 Hz); needs 80 SPS to be fresh
const unsigned long TARE_WINDOW_MS = 1000;     // TARE averages this long
const unsigned long CHANNEL_TIMEOUT_MS = 500;  // no conversion this long: E,channel i timeout
const unsigned long BAUD_RATE = 115200;

// ---------------------------------------------------------------- protocol constants
const uint8_t N_CHANNELS = sizeof(DOUT_PINS) / sizeof(DOUT_PINS[0]);
static_assert(sizeof(SCK_PINS) == sizeof(DOUT_PINS), "one SCK pin per DOUT pin");
static_assert(N_CHANNELS >= 1 && N_CHANNELS <= 16, "the protocol carries 1 to 16 channels");

const uint8_t PROTOCOL_VERSION = 2;
const char BOARD_NAME[] = "floorloc-hx711";
const uint16_t MAX_BODY = 291;    // '$' + body + '*' + 4 hex digits + "\r\n" <= 300 bytes (16 channels: 277)
const unsigned long AGE_MAX = 65535;  // a G line's largest age [ms]
const uint8_t COMMAND_MAX = 64;   // longest command line accepted
const uint8_t ECHO_MAX = 24;      // characters of an unknown command echoed back
const char HEX_DIGITS[] = "0123456789ABCDEF";

// ---------------------------------------------------------------- state
int32_t latest[N_CHANNELS];                // latest conversion of each channel, sign-extended (0 before the first)
bool fresh[N_CHANNELS];                    // a conversion arrived since the previous frame
unsigned long lastConversionMs[N_CHANNELS];
bool timedOut[N_CHANNELS];                 // the timeout error was sent; cleared by the next conversion

uint32_t seq = 0;                          // frames sent since boot (wraps at 2^32, as the protocol says)
unsigned long nextFrameMs;
bool streaming = true;

bool taring = false;
unsigned long tareStartMs;
int32_t tareSum[N_CHANNELS];               // at most 255 samples of 2^23: fits in 32 bits
uint8_t tareCount[N_CHANNELS];

char body[MAX_BODY + 1];                   // the line being built, between '$' and '*'
uint16_t bodyLength;

char command[COMMAND_MAX + 1];
uint8_t commandLength = 0;
bool commandTooLong = false;

// ---------------------------------------------------------------- CRC-16/CCITT-FALSE
uint16_t crc16(const char *data, uint16_t length) {
  uint16_t crc = 0xFFFF;
  for (uint16_t i = 0; i < length; i++) {
    crc ^= (uint16_t)(uint8_t)data[i] << 8;
    for (uint8_t bit = 0; bit < 8; bit++) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
  }
  return crc;
}

// ---------------------------------------------------------------- building a line
// The line is built in `body` and the CRC computed over exactly those bytes before they are written.
// Numbers go through ltoa/ultoa, not sprintf (AVR's sprintf needs care with long; %ld is easy to get wrong).
// Counts are int32_t throughout: an AVR long is 32 bits, but code that says int32_t means it everywhere.

void appendChar(char c) {
  if (bodyLength < MAX_BODY) body[bodyLength++] = c;  // cannot overflow for N <= 16; a guard all the same
}

void appendText(const char *text) {
  while (*text) appendChar(*text++);
}

void startBody(char type) {
  bodyLength = 0;
  appendChar(type);
}

void fieldText(const char *text) {
  appendChar(',');
  appendText(text);
}

void fieldUnsigned(uint32_t value) {
  char digits[11];  // 4294967295 and the terminator
  ultoa((unsigned long)value, digits, 10);
  fieldText(digits);
}

void fieldSigned(int32_t value) {
  char digits[12];  // -2147483648 and the terminator
  ltoa((long)value, digits, 10);
  fieldText(digits);
}

void fieldHex(uint16_t value) {  // upper case, no leading zeros ("0" for zero)
  char digits[5];
  uint8_t n = 0;
  for (int8_t shift = 12; shift >= 0; shift -= 4) {
    uint8_t nibble = (value >> shift) & 0xF;
    if (nibble != 0 || n > 0 || shift == 0) digits[n++] = HEX_DIGITS[nibble];
  }
  digits[n] = '\0';
  fieldText(digits);
}

void sendBody() {
  uint16_t crc = crc16(body, bodyLength);
  char tail[7] = {'*', HEX_DIGITS[(crc >> 12) & 0xF], HEX_DIGITS[(crc >> 8) & 0xF], HEX_DIGITS[(crc >> 4) & 0xF],
                  HEX_DIGITS[crc & 0xF], '\r', '\n'};
  // Serial.write blocks while its 64-byte buffer is full (about 5 ms for a 4-channel frame at 115200
  // baud).  A chip that becomes ready meanwhile keeps its conversion until we read it.
  Serial.write('$');
  Serial.write((const uint8_t *)body, bodyLength);
  Serial.write((const uint8_t *)tail, sizeof(tail));
}

void sendError(const char *text) {  // text: printable ASCII, no '$' or '*', at most 64 characters
  startBody('E');
  fieldText(text);
  sendBody();
}

void sendAck(const char *what) {
  startBody('A');
  fieldText(what);
  sendBody();
}

// ---------------------------------------------------------------- the HX711
// Data is ready when DOUT goes low.  Then 24 clock pulses shift the conversion out, MSB first (DOUT is
// valid 0.1 us after each rising edge), and a 25th pulse selects channel A, gain 128, for the next
// conversion (26 pulses: B/32; 27: A/64).  SCK high for more than 60 us powers the chip down, so
// interrupts (Serial, millis) are held off during each high phase; the low phase has no limit.
int32_t readHX711(uint8_t channel) {
  const uint8_t dout = DOUT_PINS[channel];
  const uint8_t sck = SCK_PINS[channel];
  uint32_t raw = 0;
  for (uint8_t pulse = 0; pulse < 25; pulse++) {
    noInterrupts();
    digitalWrite(sck, HIGH);
    delayMicroseconds(1);
    uint8_t bit = digitalRead(dout);
    digitalWrite(sck, LOW);
    interrupts();
    delayMicroseconds(1);
    if (pulse < 24) raw = (raw << 1) | bit;
  }
  if (raw & 0x800000UL) raw |= 0xFF000000UL;  // sign-extend the 24-bit two's complement value
  return (int32_t)raw;  // int32_t, not long: the same on AVR (32-bit long) and anywhere else
}

void pollChannels(unsigned long now) {
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    if (digitalRead(DOUT_PINS[ch]) == LOW) {  // this chip is ready: read it now, whatever the others do
      int32_t value = readHX711(ch);
      latest[ch] = value;
      fresh[ch] = true;
      lastConversionMs[ch] = now;
      timedOut[ch] = false;
      if (taring && tareCount[ch] < 255) {
        tareSum[ch] += value;
        tareCount[ch]++;
      }
    } else if (!timedOut[ch] && now - lastConversionMs[ch] > CHANNEL_TIMEOUT_MS) {
      timedOut[ch] = true;  // report once; a chip that is unplugged or unpowered never pulls DOUT low
      char text[24] = "channel ";
      char digits[4];
      utoa(ch, digits, 10);  // channels count from 0, as on the host
      strcat(text, digits);
      strcat(text, " timeout");
      sendError(text);
    }
  }
}

// ---------------------------------------------------------------- frames
void sendFrame(unsigned long now) {
  uint16_t mask = 0;
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    if (fresh[ch]) mask |= (uint16_t)1 << ch;
  }
  startBody('G');  // version 2: a frame with ages (version 1 sent F, without them)
  fieldUnsigned(seq);
  fieldUnsigned(now);
  fieldHex(mask);
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) fieldSigned(latest[ch]);
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {  // version 2: when each value was read, as its age [ms]
    unsigned long age = now - lastConversionMs[ch];
    fieldUnsigned(age < AGE_MAX ? age : AGE_MAX);
  }
  sendBody();
  seq++;  // uint32_t: wraps at 2^32
}

void sendBoot() {
  startBody('B');
  fieldUnsigned(PROTOCOL_VERSION);
  fieldUnsigned(N_CHANNELS);
  fieldUnsigned(HX711_SPS);
  sendBody();
}

// ---------------------------------------------------------------- tare
void startTare(unsigned long now) {  // a TARE during a window restarts it
  sendAck("TARE");
  taring = true;
  tareStartMs = now;
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    tareSum[ch] = 0;
    tareCount[ch] = 0;
  }
}

void finishTare() {
  taring = false;
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    if (tareCount[ch] == 0) {
      char text[40] = "tare failed: channel ";
      char digits[4];
      utoa(ch, digits, 10);  // channels count from 0, as on the host
      strcat(text, digits);
      strcat(text, " no data");
      sendError(text);
      return;
    }
  }
  startBody('T');
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    int32_t n = tareCount[ch];
    int32_t sum = tareSum[ch];
    // the mean, rounded half away from zero (C division truncates towards zero)
    int32_t mean = sum >= 0 ? (sum + n / 2) / n : (sum - n / 2) / n;
    fieldSigned(mean);
  }
  sendBody();
}

// ---------------------------------------------------------------- commands
void handleCommand(const char *text, unsigned long now) {
  if (text[0] == '\0') return;
  if (strcmp(text, "ID") == 0) {
    startBody('I');
    fieldText(BOARD_NAME);
    fieldUnsigned(PROTOCOL_VERSION);
    fieldUnsigned(N_CHANNELS);
    fieldUnsigned(HX711_SPS);
    sendBody();
  } else if (strcmp(text, "START") == 0) {
    streaming = true;
    sendAck("START");
  } else if (strcmp(text, "STOP") == 0) {
    streaming = false;  // seq does not advance while stopped, so START leaves no gap
    sendAck("STOP");
  } else if (strcmp(text, "TARE") == 0) {
    startTare(now);
  } else {
    char message[16 + ECHO_MAX + 1] = "unknown command ";
    uint8_t length = strlen(message);
    for (uint8_t i = 0; text[i] != '\0' && i < ECHO_MAX; i++) {
      char c = text[i];
      message[length++] = (c >= ' ' && c <= '~' && c != '$' && c != '*') ? c : '?';
    }
    message[length] = '\0';
    sendError(message);
  }
}

void pollSerial(unsigned long now) {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      command[commandLength] = '\0';
      if (commandTooLong) {
        sendError("command too long");
      } else {
        handleCommand(command, now);
      }
      commandLength = 0;
      commandTooLong = false;
    } else if (commandLength < COMMAND_MAX) {
      command[commandLength++] = c;
    } else {
      commandTooLong = true;
    }
  }
}

// ---------------------------------------------------------------- setup and loop
void setup() {
  Serial.begin(BAUD_RATE);
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) {
    pinMode(SCK_PINS[ch], OUTPUT);
    digitalWrite(SCK_PINS[ch], LOW);     // SCK low wakes the chip (and keeps it awake)
    pinMode(DOUT_PINS[ch], INPUT_PULLUP);  // a missing chip reads high: never ready, reported by the timeout
    latest[ch] = 0;
    fresh[ch] = false;
    timedOut[ch] = false;
  }
  unsigned long now = millis();
  for (uint8_t ch = 0; ch < N_CHANNELS; ch++) lastConversionMs[ch] = now;
  sendBoot();  // the first ~100 ms of conversions (80 SPS) are the chips settling after power-up
  nextFrameMs = now + FRAME_PERIOD_MS;
}

void loop() {
  unsigned long now = millis();
  pollChannels(now);
  pollSerial(now);
  if ((long)(now - nextFrameMs) >= 0) {  // signed difference: correct across the millis() wrap
    if (streaming) sendFrame(now);
    for (uint8_t ch = 0; ch < N_CHANNELS; ch++) fresh[ch] = false;
    nextFrameMs += FRAME_PERIOD_MS;     // a fixed period, no drift
    if ((long)(now - nextFrameMs) >= 0) nextFrameMs = now + FRAME_PERIOD_MS;  // fell a period behind: skip, don't burst
  }
  if (taring && now - tareStartMs >= TARE_WINDOW_MS) finishTare();
}
