#include "inputs.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "board.h"
#include "pulses.h"

#define QUEUE 16 /* a power of two */

static volatile struct input_event queue[QUEUE];
static volatile uint8_t head, tail;
static volatile uint16_t dropped;
static volatile uint8_t last_levels;

void inputs_init(void)
{
	INPUT_DDR &= ~INPUT_MASK;
	INPUT_PORT |= INPUT_MASK; /* pull-ups: a switch to ground reads 0 when closed */
	last_levels = INPUT_PIN & INPUT_MASK;
	INPUT_PCMSK = INPUT_MASK;
	PCICR |= _BV(INPUT_PCIE);
}

ISR(INPUT_PCINT_vect)
{
	uint8_t levels = INPUT_PIN & INPUT_MASK;
	uint8_t changed = levels ^ last_levels;
	last_levels = levels;
	if (!changed)
		return;
	struct clock_stamp stamp = clock_stamp_isr();
	uint32_t index = pulses_index_isr();
	for (uint8_t line = 0; line < INPUT_LINES; line++) {
		if (!(changed & _BV(line)))
			continue;
		uint8_t next = (head + 1) & (QUEUE - 1);
		if (next == tail) {
			dropped++;
			continue;
		}
		queue[head].line = line;
		queue[head].level = (levels >> line) & 1;
		queue[head].pulse_index = index;
		queue[head].stamp.ms = stamp.ms;
		queue[head].stamp.ticks = stamp.ticks;
		head = next;
	}
}

uint8_t inputs_take(struct input_event *event)
{
	uint8_t taken = 0;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
		if (head != tail) {
			event->line = queue[tail].line;
			event->level = queue[tail].level;
			event->pulse_index = queue[tail].pulse_index;
			event->stamp.ms = queue[tail].stamp.ms;
			event->stamp.ticks = queue[tail].stamp.ticks;
			tail = (tail + 1) & (QUEUE - 1);
			taken = 1;
		}
	}
	return taken;
}

uint8_t inputs_pending(void)
{
	return head != tail;
}

uint16_t inputs_dropped(void)
{
	uint16_t value;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { value = dropped; }
	return value;
}
