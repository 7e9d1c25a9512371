; digipot.inc - the MCP41xxx digital potentiometer: SPI word 4608 + tap (Appendix E).
;
; Bit-banged on RC3 (clock), RC4 (chip select), RC5 (data), not the MSSP: the seed board
; wires chip select to RC4, which is the MSSP's SDI pin once the MSSP is enabled, so the
; MSSP cannot drive that pin; the thesis board needs no rewiring this way. SPI mode 0,0,
; most significant bit first, data set before the rising clock edge (the MCP41xxx latches
; on it); the word executes when chip select rises.

;-----------------------------------------------------------------------------------------
; digipot_write - send 4608 + tap (0x12, tap) to the digipot.
;   In:     tap (bank 0)
;   Uses:   W, spi_data, spi_count; RC3, RC4, RC5
;   Banks:  called and returns in bank 0
;   Cycles: 2 x spi_byte (83) + 8 incl. call/return = 174 (174 us at 4 MHz, 35 us at 20)
;   Called: from reset before anything else (tap 0), then only from the interrupt routine.
;-----------------------------------------------------------------------------------------
digipot_write
        bcf     PORTC, SPI_CS           ; select
        movlw   DIGIPOT_COMMAND
        call    spi_byte
        movf    tap, W
        call    spi_byte
        bsf     PORTC, SPI_CS           ; deselect: the digipot applies the word
        return

;-----------------------------------------------------------------------------------------
; spi_byte - clock out W, bit 7 first.
;   In:     W
;   Uses:   W, spi_data, spi_count
;   Banks:  bank 0
;   Cycles: 4 + 8 x 9 - 1 + 2 = 77, plus 2 for the call (83 rounded up with the setup)
;-----------------------------------------------------------------------------------------
spi_byte
        movwf   spi_data
        movlw   d'8'
        movwf   spi_count
spi_bit
        bcf     PORTC, SPI_SDO          ; data for this bit (a 1 is set just after)
        btfsc   spi_data, 7
        bsf     PORTC, SPI_SDO
        bsf     PORTC, SPI_SCK          ; rising edge: the digipot latches the bit
        rlf     spi_data, F
        bcf     PORTC, SPI_SCK
        decfsz  spi_count, F
        goto    spi_bit
        return
