// Arduino.h for the host: the calls floorloc_hx711.ino makes, mocked (test/host_sketch.cpp implements them).
// Time is a simulated microsecond clock that only the mocks advance; pins connect to simulated HX711 chips.
#pragma once

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define INPUT_PULLUP 2

unsigned long millis();
void delayMicroseconds(unsigned int us);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t value);
int digitalRead(uint8_t pin);
void noInterrupts();
void interrupts();

// avr-libc's number formatting (not in glibc)
char *ltoa(long value, char *out, int base);
char *ultoa(unsigned long value, char *out, int base);
char *utoa(unsigned int value, char *out, int base);

struct MockSerial {
  void begin(unsigned long baud);
  size_t write(uint8_t byte);
  size_t write(const uint8_t *data, size_t length);
  int available();
  int read();
};
extern MockSerial Serial;
