#include "uart.h"

#include "board.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#define RX_RING 128 /* a power of two: the index wraps by masking */

static volatile uint8_t rx_ring[RX_RING];
static volatile uint8_t rx_head, rx_tail;
static volatile uint16_t rx_overruns;

void uart_init(void)
{
	/* Double speed: UBRR 16 gives 117647 baud (2.1 %), as the Arduino core does. */
	UCSR0A = _BV(U2X0);
	UBRR0 = (F_CPU / (8UL * UART_BAUD)) - 1;
	UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
	UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(UART_RX_vect)
{
	uint8_t byte = UDR0;
	uint8_t next = (rx_head + 1) & (RX_RING - 1);
	if (next == rx_tail) {
		rx_overruns++;
		return;
	}
	rx_ring[rx_head] = byte;
	rx_head = next;
}

int16_t uart_read(void)
{
	if (rx_head == rx_tail)
		return -1;
	uint8_t byte = rx_ring[rx_tail];
	rx_tail = (rx_tail + 1) & (RX_RING - 1);
	return byte;
}

uint8_t uart_available(void)
{
	return rx_head != rx_tail;
}

uint16_t uart_overruns(void)
{
	uint16_t count;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { count = rx_overruns; }
	return count;
}

void uart_write(const uint8_t *data, uint8_t length)
{
	while (length--) {
		while (!(UCSR0A & _BV(UDRE0)))
			;
		UDR0 = *data++;
	}
}
