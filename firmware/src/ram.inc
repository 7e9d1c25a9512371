; ram.inc - variables. Bank 0 general purpose RAM (0x20..) and the shared RAM (0x70..0x7F,
; seen from every bank) for the interrupt context.

        cblock  0x20
        ; applied state (written by the interrupt routine only, once interrupts are on)
        tap                     ; digipot tap now applied, 0..MAX_TAP
        silence_ticks           ; 10 ms ticks left before the host-silence vent; 0 = none
        ; digipot SPI (spi.inc)
        spi_data
        spi_count
        ; command receiver (parser.inc)
        rx_byte                 ; byte being handled
        rx_len                  ; bytes held in rx_line
        rx_discard              ; bit 0: drop the line up to its '\n' (bad or over-long)
        rx_line:LINE_MAX        ; the current line, without its '\n'
        rx_value                ; tap being decoded
        ; main loop (adc.inc, frame.inc)
        delay_count
        adc_h                   ; ADC result, right justified (ADRESH:ADRESL)
        adc_l
        mul_count
        mcand0                  ; multiplicand 5000, shifted left per bit (24 bit)
        mcand1
        mcand2
        prod0                   ; adc * 5000 (24 bit)
        prod1
        prod2
        mv_h                    ; millivolts = prod >> 10 (0..4995)
        mv_l
        digit_3                 ; ASCII digits of the millivolts, thousands first
        digit_2
        digit_1
        digit_0
        tap_seen                ; tap as read for this frame
        tap_2                   ; ASCII digits of tap_seen
        tap_1
        tap_0
        count_2                 ; frame counter mod 1000 as three ASCII digits
        count_1
        count_0
        endc

        cblock  0x70            ; shared RAM: interrupt context
        w_save
        status_save
        pclath_save
        fsr_save
        endc
