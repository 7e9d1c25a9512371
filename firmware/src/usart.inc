; usart.inc - the USART: 8N1, transmit polled by the main loop, receive by interrupt.

;-----------------------------------------------------------------------------------------
; usart_init - baud generator, transmitter and receiver on, receive interrupt enabled.
;   Uses:   W
;   Banks:  called in bank 0, returns in bank 0
;   Cycles: 16 incl. call/return
;   Needs:  TRISC<7:6> set (done in init)
;-----------------------------------------------------------------------------------------
usart_init
        bsf     STATUS, RP0             ; bank 1
        movlw   BRG_VALUE
        movwf   SPBRG
        movlw   b'00000100'             ; asynchronous, BRGH high speed
        movwf   TXSTA
        bcf     STATUS, RP0             ; bank 0
        movlw   b'10010000'             ; SPEN serial port on, CREN continuous receive
        movwf   RCSTA
        bsf     STATUS, RP0             ; bank 1
        bsf     TXSTA, TXEN             ; last, as in the data sheet's sequence
        bsf     PIE1, RCIE
        bcf     STATUS, RP0             ; bank 0
        return

;-----------------------------------------------------------------------------------------
; tx_byte - wait until TXREG is free, then put W in it (the byte after the one on the line).
;   In:     W (kept)
;   Banks:  bank 0
;   Cycles: 5 incl. call/return when TXREG is free, else 3 per loop while it is not
;-----------------------------------------------------------------------------------------
tx_byte
        btfss   PIR1, TXIF
        goto    tx_byte
        movwf   TXREG
        return

;-----------------------------------------------------------------------------------------
; usart_receive - interrupt part: take every byte waiting in the receive FIFO.
;   A framing error (a bad stop bit: noise, a wrong baud) spoils the line being received;
;   an overrun (bytes lost) also does, and stops the receiver until CREN is toggled, which
;   is done here, so no input can leave the receiver stopped.
;   Uses:   W, FSR and the parser's variables (parser_byte)
;   Banks:  bank 0
;   Cycles: 10 per byte + parser_byte (at most 52); 14 + 2 bytes for an overrun
;-----------------------------------------------------------------------------------------
usart_receive
        btfsc   RCSTA, OERR
        goto    usart_overrun
        btfss   PIR1, RCIF
        return                          ; FIFO empty
        btfsc   RCSTA, FERR             ; FERR belongs to the byte at the FIFO's head
        goto    usart_framing
        movf    RCREG, W
        call    parser_byte
        goto    usart_receive
usart_framing
        movf    RCREG, W                ; drop the byte (reading clears FERR)
        call    parser_spoil
        goto    usart_receive
usart_overrun
        bcf     RCSTA, CREN             ; clears OERR ...
        bsf     RCSTA, CREN             ; ... and receives again
        movf    RCREG, W                ; the two bytes before the loss are dropped
        movf    RCREG, W
        call    parser_spoil
        goto    usart_receive
