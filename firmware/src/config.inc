; config.inc - clock selection, configuration word, clock-dependent constants.
;
; One source for both boards; the clock is chosen at assembly time:
;   gpasm -D CLOCK_MHZ=4  ...   thesis board: XT 4 MHz crystal, 9600 baud
;   gpasm -D CLOCK_MHZ=20 ...   20 MHz crystal (HS), 115200 baud
; Without a definition the thesis board (4 MHz) is built.

#ifndef CLOCK_MHZ
#define CLOCK_MHZ 4
#endif

        if CLOCK_MHZ == 4
OSC_CONFIG      equ     _XT_OSC
; 9600 baud: BRGH = 1, SPBRG = 4 MHz / (16 * 9600) - 1 = 25 -> 9615 baud (+0.16 %)
BRG_VALUE       equ     d'25'
; ADC clock Fosc/8: TAD = 2.0 us (data sheet minimum 1.6 us); channel AN1, ADC on
ADCON0_VALUE    equ     b'01001001'
; acquisition wait: 3 cycles per count + 4, 1 cycle = 1 us -> 7 counts = 25 us >= 20 us
ACQ_COUNT       equ     d'7'
; host-silence tick: Timer1 at Fosc/4 = 1 MHz, CCP1 special event every 10000 -> 10 ms
TICK_CYCLES     equ     d'10000'
        else
        if CLOCK_MHZ == 20
OSC_CONFIG      equ     _HS_OSC
; 115200 baud: BRGH = 1, SPBRG = 20 MHz / (16 * 115200) - 1 = 9.85 -> 10 -> 113636 baud
; (-1.36 %, inside a UART's tolerance; the nearest the 16F877A's generator can make)
BRG_VALUE       equ     d'10'
; ADC clock Fosc/32: TAD = 1.6 us (the data sheet minimum); channel AN1, ADC on
ADCON0_VALUE    equ     b'10001001'
; acquisition wait: 1 cycle = 0.2 us -> 34 counts = 106 cycles = 21.2 us >= 20 us
ACQ_COUNT       equ     d'34'
; host-silence tick: Timer1 at Fosc/4 = 5 MHz, CCP1 special event every 50000 -> 10 ms
TICK_CYCLES     equ     d'50000'
        else
        error   "CLOCK_MHZ must be 4 or 20"
        endif
        endif

; Oscillator per clock, watchdog on, power-up timer on, brown-out reset on, low-voltage
; programming off (RB3 is plain I/O; program with MCLR high voltage), no code or data
; protection, no write protection, no in-circuit debugger.
        __CONFIG OSC_CONFIG & _WDT_ON & _PWRTE_ON & _BOREN_ON & _LVP_OFF & _CPD_OFF & _WRT_OFF & _DEBUG_OFF & _CP_OFF

; Protocol constants (docs/interfaces.md, "Serial link")
MAX_TAP         equ     d'218'  ; tap of 6 bar: the firmware's own last line of defence
SILENCE_TICKS   equ     d'50'   ; 50 x 10 ms = 0.5 s without a valid command vents
LINE_MAX        equ     d'5'    ; longest command line before its '\n': "T255\r"
DIGIPOT_COMMAND equ     0x12    ; high byte of SPI word 4608 + tap (Appendix E)

; Pins (Appendix E): RC4 chip select, RC5 data, RC3 clock of the MCP41xxx digipot;
; RC6 TX, RC7 RX of the USART; RA1 (AN1) the Hall sensor.
SPI_SCK         equ     3
SPI_CS          equ     4
SPI_SDO         equ     5
