/* OpenMonkeyStudio trigger box: the camera trigger pulse train, exact bursts, a pulse
 * counter, input-line events and a host watchdog, over the framed protocol of
 * docs/triggerbox-protocol.md. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <string.h>

#include "board.h"
#include "clock.h"
#include "inputs.h"
#include "pulses.h"
#include "uart.h"
#include "wire.h"

#define FIRMWARE_MAJOR 1
#define FIRMWARE_MINOR 0
#define FIRMWARE_PATCH 0
#define WATCHDOG_MIN_MS 10
#define WATCHDOG_MAX_MS 60000

enum box_state { IDLE = 0, CONFIGURED = 1, ARMED = 2, RUNNING = 3, TRIPPED = 4 };
enum status_flag { FLAG_WATCHDOG_ENABLED = 1, FLAG_WATCHDOG_TRIPPED = 2, FLAG_SYNC_CODE = 4 };

static enum box_state state = IDLE;
static struct timer_plan plan;
static uint8_t have_plan, tripped, started;
static uint16_t watchdog_ms; /* 0: off, the default */
static uint32_t last_host_ms, start_us;
static uint16_t rx_errors;
static uint8_t event_seq;

static uint8_t rx_buffer[MAX_ENCODED];
static uint8_t rx_length, rx_overlong;

static void ack(const struct frame *command, const uint8_t *data, uint8_t length)
{
	uint8_t payload[MAX_PAYLOAD];
	payload[0] = command->type;
	memcpy(payload + 1, data, length);
	frame_send(MSG_ACK, command->seq, payload, length + 1);
}

static void nak(const struct frame *command, enum error_code code)
{
	uint8_t payload[2] = {command->type, code};
	frame_send(MSG_NAK, command->seq, payload, 2);
}

static void event(enum message_type type, const uint8_t *payload, uint8_t length)
{
	frame_send(type, event_seq++, payload, length);
}

static uint32_t us_since_start(void)
{
	return started ? clock_us() - start_us : 0;
}

static void send_count_event(enum message_type type, uint32_t pulses)
{
	uint8_t payload[8];
	put_u32(payload, pulses);
	put_u32(payload + 4, us_since_start());
	event(type, payload, sizeof(payload));
}

static void reply_identity(const struct frame *command)
{
	static const char name[] = BOARD_NAME;
	uint8_t data[17 + sizeof(name) - 1];
	data[0] = PROTOCOL_VERSION;
	data[1] = FIRMWARE_MAJOR;
	data[2] = FIRMWARE_MINOR;
	data[3] = FIRMWARE_PATCH;
	put_u32(data + 4, F_CPU);
	put_u32(data + 8, pulses_min_rate_mhz());
	put_u32(data + 12, PULSES_MAX_RATE_MHZ);
	data[16] = INPUT_LINES;
	memcpy(data + 17, name, sizeof(name) - 1);
	ack(command, data, sizeof(data));
}

static void set_rate(const struct frame *command)
{
	if (state == RUNNING)
		return nak(command, ERR_BAD_STATE);
	struct timer_plan wanted;
	if (pulses_plan(get_u32(command->payload), get_u16(command->payload + 4), &wanted))
		return nak(command, ERR_OUT_OF_RANGE);
	plan = wanted;
	have_plan = 1;
	state = CONFIGURED;
	uint8_t data[8];
	put_u32(data, plan.ticks * plan.prescaler);
	put_u32(data + 4, plan.high_ticks * plan.prescaler);
	ack(command, data, sizeof(data));
}

static void reply_status(const struct frame *command)
{
	uint8_t data[26];
	uint8_t flags = (watchdog_ms ? FLAG_WATCHDOG_ENABLED : 0) |
			(tripped ? FLAG_WATCHDOG_TRIPPED : 0) | (pulses_sync_code() ? FLAG_SYNC_CODE : 0);
	data[0] = state;
	data[1] = flags;
	put_u32(data + 2, pulses_count());
	put_u32(data + 6, pulses_target());
	put_u32(data + 10, have_plan ? plan.ticks * plan.prescaler : 0);
	put_u32(data + 14, have_plan ? plan.high_ticks * plan.prescaler : 0);
	put_u32(data + 18, us_since_start());
	put_u16(data + 22, inputs_dropped());
	put_u16(data + 24, rx_errors + uart_overruns());
	ack(command, data, sizeof(data));
}

/* The payload length each command needs at least. */
static int8_t needed_length(uint8_t type)
{
	switch (type) {
	case MSG_IDENTIFY: case MSG_ARM: case MSG_STOP: case MSG_STATUS: case MSG_HEARTBEAT:
		return 0;
	case MSG_SET_RATE:
		return 6;
	case MSG_START:
		return 4;
	case MSG_WATCHDOG:
		return 2;
	case MSG_SYNC_CODE:
		return 1;
	default:
		return -1;
	}
}

static void handle(const struct frame *command)
{
	last_host_ms = clock_ms(); /* any valid frame shows the host is alive */
	if (command->version != PROTOCOL_VERSION)
		return nak(command, ERR_BAD_VERSION);
	int8_t needed = needed_length(command->type);
	if (needed < 0)
		return nak(command, ERR_UNKNOWN_TYPE);
	if (command->length < needed)
		return nak(command, ERR_BAD_LENGTH);
	uint8_t data[4];
	switch (command->type) {
	case MSG_IDENTIFY:
		return reply_identity(command);
	case MSG_SET_RATE:
		return set_rate(command);
	case MSG_ARM:
		if (!have_plan || state == RUNNING)
			return nak(command, ERR_BAD_STATE);
		pulses_arm(&plan);
		state = ARMED;
		tripped = 0;
		return ack(command, 0, 0);
	case MSG_START:
		if (state != ARMED)
			return nak(command, ERR_BAD_STATE);
		start_us = clock_us();
		started = 1;
		pulses_start(get_u32(command->payload));
		state = RUNNING;
		return ack(command, 0, 0);
	case MSG_STOP:
		put_u32(data, pulses_stop());
		state = have_plan ? CONFIGURED : IDLE;
		tripped = 0;
		return ack(command, data, 4);
	case MSG_STATUS:
		return reply_status(command);
	case MSG_WATCHDOG: {
		uint16_t timeout = get_u16(command->payload);
		if (timeout && (timeout < WATCHDOG_MIN_MS || timeout > WATCHDOG_MAX_MS))
			return nak(command, ERR_OUT_OF_RANGE);
		watchdog_ms = timeout;
		return ack(command, 0, 0);
	}
	case MSG_HEARTBEAT:
		return ack(command, 0, 0);
	case MSG_SYNC_CODE:
		pulses_set_sync_code(command->payload[0] != 0);
		return ack(command, 0, 0);
	}
}

static void receive(uint8_t byte)
{
	if (byte != 0) {
		if (rx_length < sizeof(rx_buffer))
			rx_buffer[rx_length++] = byte;
		else
			rx_overlong = 1;
		return;
	}
	/* A delimiter: a bad frame is counted and dropped unanswered (its sequence number
	 * cannot be trusted); the host's reply timeout reports it. */
	struct frame command;
	if (rx_overlong || (rx_length && frame_decode(rx_buffer, rx_length, &command)))
		rx_errors++;
	else if (rx_length)
		handle(&command);
	rx_length = 0;
	rx_overlong = 0;
}

static void send_input_events(void)
{
	struct input_event input;
	while (inputs_take(&input)) {
		uint8_t payload[10];
		payload[0] = input.line;
		payload[1] = input.level;
		put_u32(payload + 2, input.pulse_index);
		put_u32(payload + 6, started ? clock_stamp_us(input.stamp) - start_us : clock_stamp_us(input.stamp));
		event(MSG_EVENT_INPUT, payload, sizeof(payload));
	}
}

static void check_watchdog(void)
{
	if (!watchdog_ms || state != RUNNING)
		return;
	if (clock_ms() - last_host_ms <= watchdog_ms)
		return;
	uint32_t emitted = pulses_stop();
	state = TRIPPED;
	tripped = 1;
	send_count_event(MSG_EVENT_WATCHDOG, emitted);
}

int main(void)
{
	uint8_t reset_flags = MCUSR;
	MCUSR = 0;
	pulses_init();
	clock_init();
	uart_init();
	inputs_init();
	set_sleep_mode(SLEEP_MODE_IDLE);
	sei();
	event(MSG_EVENT_BOOT, &reset_flags, 1);

	for (;;) {
		int16_t byte;
		while ((byte = uart_read()) >= 0)
			receive(byte);
		if (pulses_take_burst_done()) {
			state = CONFIGURED;
			send_count_event(MSG_EVENT_BURST_COMPLETE, pulses_count());
		}
		send_input_events();
		check_watchdog();
		/* Sleep until the next interrupt (the 1 ms tick at the latest); testing the
		 * queues with interrupts off closes the race with an ISR that just filled one. */
		cli();
		if (!uart_available() && !inputs_pending() && !pulses_burst_pending()) {
			sleep_enable();
			sei();
			sleep_cpu();
			sleep_disable();
		}
		sei();
	}
}
