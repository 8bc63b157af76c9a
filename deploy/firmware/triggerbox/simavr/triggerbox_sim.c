/* Runs the trigger-box firmware in simavr with its UART on a pseudo-terminal.
 *
 *   triggerbox-sim FIRMWARE.elf [-m atmega328p|atmega2560] [-f 16000000]
 *
 * stdout (line-buffered): "PTY <path>" once the UART bridge is up, then one line per
 * rising edge of the pulse output: "PULSE <count> <simulated ns> <sync LED level>".
 * stdin: "INPUT <line> <level>" drives an input line; "QUIT" or end of input exits.
 * The simulator sleeps through the firmware's idle sleep, so simulated time keeps pace
 * with wall-clock time (or falls behind it on a loaded host, never ahead).
 */
#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "uart_pty.h"

struct board {
	const char *mcu;
	char pulse_port;
	int pulse_bit;
	char sync_port;
	int sync_bit;
	char input_port;
};

static const struct board boards[] = {
	{"atmega328p", 'B', 1, 'B', 5, 'C'},
	{"atmega2560", 'B', 5, 'B', 7, 'K'},
};

static avr_t *avr;
static uart_pty_t uart_pty;
static const struct board *board;
static unsigned long pulses;
static int pulse_level, sync_level;
static volatile sig_atomic_t quit;

static void on_pulse_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	int level = value != 0;
	if (level && !pulse_level) {
		pulses++;
		printf("PULSE %lu %llu %d\n", pulses,
		       (unsigned long long)(avr->cycle * 1000000000ULL / avr->frequency), sync_level);
	}
	pulse_level = level;
}

static void on_sync_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	sync_level = value != 0;
}

static void on_signal(int signal)
{
	(void)signal;
	quit = 1;
}

/* Reads one command from stdin when one is waiting; returns 0 on QUIT or end of input. */
static int poll_commands(void)
{
	struct pollfd fd = {.fd = STDIN_FILENO, .events = POLLIN};
	if (poll(&fd, 1, 0) <= 0)
		return 1;
	char line[64];
	if (!fgets(line, sizeof(line), stdin))
		return 0;
	int input, level;
	if (sscanf(line, "INPUT %d %d", &input, &level) == 2 && input >= 0 && input < 8) {
		avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(board->input_port), input),
			      level != 0);
		return 1;
	}
	if (strncmp(line, "QUIT", 4) == 0)
		return 0;
	fprintf(stderr, "triggerbox-sim: unknown command %s", line);
	return 1;
}

/* uart_pty_connect links /tmp/simavr-uart0 to the pty; remove our link so that nothing
 * is left behind (and parallel runs do not see each other's). */
static void remove_uart_link(void)
{
	char target[128];
	ssize_t length = readlink("/tmp/simavr-uart0", target, sizeof(target) - 1);
	if (length <= 0)
		return;
	target[length] = 0;
	if (strcmp(target, uart_pty.pty.slavename) == 0)
		unlink("/tmp/simavr-uart0");
}

int main(int argc, char *argv[])
{
	const char *mcu = "atmega328p";
	unsigned long frequency = 16000000;
	const char *firmware_path = NULL;
	for (int i = 1; i < argc; i++) {
		if (!strcmp(argv[i], "-m") && i + 1 < argc)
			mcu = argv[++i];
		else if (!strcmp(argv[i], "-f") && i + 1 < argc)
			frequency = strtoul(argv[++i], NULL, 10);
		else if (!firmware_path)
			firmware_path = argv[i];
		else {
			fprintf(stderr, "triggerbox-sim: unexpected argument %s\n", argv[i]);
			return 2;
		}
	}
	if (!firmware_path) {
		fprintf(stderr, "usage: %s FIRMWARE.elf [-m MCU] [-f HZ]\n", argv[0]);
		return 2;
	}
	for (size_t i = 0; i < sizeof(boards) / sizeof(boards[0]); i++)
		if (!strcmp(boards[i].mcu, mcu))
			board = &boards[i];
	if (!board) {
		fprintf(stderr, "triggerbox-sim: no pin map for MCU %s (atmega328p, atmega2560)\n", mcu);
		return 2;
	}
	setvbuf(stdout, NULL, _IOLBF, 0);

	elf_firmware_t firmware;
	memset(&firmware, 0, sizeof(firmware));
	if (elf_read_firmware(firmware_path, &firmware) != 0) {
		fprintf(stderr, "triggerbox-sim: cannot read firmware %s\n", firmware_path);
		return 1;
	}
	strncpy(firmware.mmcu, mcu, sizeof(firmware.mmcu) - 1);
	firmware.frequency = frequency;
	avr = avr_make_mcu_by_name(mcu);
	if (!avr) {
		fprintf(stderr, "triggerbox-sim: simavr has no core %s\n", mcu);
		return 1;
	}
	avr_init(avr);
	avr_load_firmware(avr, &firmware);
	avr->log = LOG_ERROR; /* not the timer model's notes on modes it does not emulate */

	avr_irq_register_notify(
		avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(board->pulse_port), board->pulse_bit),
		on_pulse_pin, NULL);
	avr_irq_register_notify(
		avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(board->sync_port), board->sync_bit),
		on_sync_pin, NULL);

	uart_pty_init(avr, &uart_pty);
	uart_pty_connect(&uart_pty, '0');
	remove_uart_link();
	signal(SIGTERM, on_signal);
	printf("PTY %s\n", uart_pty.pty.slavename);

	int state = cpu_Running;
	avr_cycle_count_t poll_every = avr->frequency / 200, next_poll = 0; /* 5 ms simulated */
	while (!quit) {
		state = avr_run(avr);
		if (state == cpu_Done || state == cpu_Crashed)
			break;
		if (avr->cycle >= next_poll) {
			next_poll = avr->cycle + poll_every;
			if (!poll_commands())
				break;
		}
	}
	/* No uart_pty_stop(): it ends the bridge thread with a SIGINT that is lost unless the
	 * thread sits in select(), and then joins it forever. Exiting closes the pty. */
	if (state == cpu_Crashed) {
		fprintf(stderr, "triggerbox-sim: the firmware crashed at pc 0x%04x\n", avr->pc);
		return 1;
	}
	return 0;
}
