/* UART0 at 115200 baud 8N1: interrupt-driven receive into a ring, polled transmit. */
#ifndef TRIGGERBOX_UART_H
#define TRIGGERBOX_UART_H

#include <stdint.h>

#define UART_BAUD 115200UL

void uart_init(void);
/* The next received byte, or -1 when none is waiting. */
int16_t uart_read(void);
uint8_t uart_available(void);
/* Bytes lost because the receive ring was full (the main loop fell behind). */
uint16_t uart_overruns(void);
void uart_write(const uint8_t *data, uint8_t length);

#endif
