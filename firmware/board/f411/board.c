/*
 * The STM32F411 "Black Pill" port of the hapticbox firmware core.
 *
 * Pins (see firmware/README.md):
 *   PA5  TIM2_CH1 (AF1)  encoder A  \  TIM2 in encoder mode 3: the 4X count
 *   PB3  TIM2_CH2 (AF1)  encoder B  /
 *   PA0  TIM5_CH1 (AF2)  encoder A  \  TIM5 free-running at 100 MHz, both-edge
 *   PA1  TIM5_CH2 (AF2)  encoder B  /  input capture: the edge time stamps
 *   PB0  ADC1_IN8        transducer (through a +/-11 V -> 0..3.3 V front end)
 *   PB13 SPI2_SCK, PB15 SPI2_MOSI (AF5), PB12 /CS: 16-bit DAC
 *   PB9  amplifier enable (push-pull, external pull-down), 1 = enabled
 *   PB4  e-stop input, PB5 amplifier-fault input (pull-ups, asserted high)
 *   PA9  USART1_TX, PA10 USART1_RX (AF7): the host link
 *   PC13 LED (active low): on while streaming
 *
 * Contexts: USART1 (priority 0) only moves bytes: received ones into rx_ring,
 * queued ones out of the core's tx ring (hbfw_tx_pop may preempt the core).
 * TIM5 CC4 (priority 1) runs hbfw_tick() once per period. The main loop feeds
 * rx_ring into the core with BASEPRI masking TIM5, so the core never preempts
 * itself, and refreshes the IWDG.
 */
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>

#include "board_config.h"
#include "hal.h"
#include "hbfw.h"
#include "stm32f411.h"

#define PRIO_USART 0x00u
#define PRIO_TICK 0x10u /* STM32F4: 4 priority bits, in the top of the byte */

static hbfw_t fw;

/* received bytes, USART ISR -> main loop */
#define RX_RING 512u
static uint8_t rx_ring[RX_RING];
static volatile uint32_t rx_head;
static volatile uint32_t rx_tail;
static volatile uint32_t rx_overflow;

/* the tick */
static volatile uint32_t tick_period;
static volatile uint32_t tick_next;
static volatile uint32_t tick_last_t; /* TIM5 time of the latest tick, for the IWDG check */
static volatile bool ticking;

/* the latest edge, per channel */
static uint32_t cap_a, cap_b;
static bool have_a, have_b;

/* --- helpers ------------------------------------------------------------------- */

static void gpio_mode(uint32_t port, unsigned pin, uint32_t mode, uint32_t pull)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (mode << (2u * pin));
    GPIO_PUPDR(port) = (GPIO_PUPDR(port) & ~(3u << (2u * pin))) | (pull << (2u * pin));
    GPIO_OSPEEDR(port) |= 3u << (2u * pin); /* very high speed */
}

static void gpio_af(uint32_t port, unsigned pin, uint32_t af)
{
    gpio_mode(port, pin, GPIO_MODE_AF, GPIO_PULL_NONE);
    if (pin < 8u) {
        GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4u * pin))) | (af << (4u * pin));
    } else {
        GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4u * (pin - 8u)))) | (af << (4u * (pin - 8u)));
    }
}

static void gpio_set(uint32_t port, unsigned pin, bool high)
{
    GPIO_BSRR(port) = high ? (1u << pin) : (1u << (pin + 16u));
}

static void nvic_enable(uint32_t irq, uint8_t prio)
{
    NVIC_IPR(irq) = prio;
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

static uint32_t basepri_raise(uint32_t level)
{
    uint32_t old;
    __asm__ volatile("mrs %0, basepri" : "=r"(old));
    __asm__ volatile("msr basepri, %0" ::"r"(level) : "memory");
    return old;
}

static void basepri_restore(uint32_t old)
{
    __asm__ volatile("msr basepri, %0" ::"r"(old) : "memory");
}

static void enable_off_now(void)
{
    gpio_set(GPIOB_BASE, 9, false);
}

/* faults: drop the enable line, then wait for the IWDG */
void HardFault_Handler(void);
void HardFault_Handler(void)
{
    enable_off_now();
    for (;;) {
    }
}

/* --- clocks and peripherals ------------------------------------------------------ */

static void clock_init(void)
{
    RCC_APB1ENR |= RCC_APB1ENR_PWREN;
    PWR_CR = (PWR_CR & ~(3u << 14)) | PWR_CR_VOS_SCALE1; /* 100 MHz needs scale 1 */
    RCC_CR |= RCC_CR_HSEON;
    while (!(RCC_CR & RCC_CR_HSERDY)) {
    }
    /* 25 MHz / M=25 = 1 MHz; x N=200 = 200 MHz VCO; / P=2 = 100 MHz; Q=4 */
    RCC_PLLCFGR = 25u | (200u << 6) | (0u << 16) | RCC_PLLCFGR_PLLSRC_HSE | (4u << 24);
    RCC_CR |= RCC_CR_PLLON;
    while (!(RCC_CR & RCC_CR_PLLRDY)) {
    }
    FLASH_ACR = FLASH_ACR_LATENCY_3WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CFGR = RCC_CFGR_PPRE1_DIV2 | RCC_CFGR_SW_PLL; /* AHB /1, APB1 /2, APB2 /1 */
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) {
    }
}

static void outputs_init(void)
{
    /* enable off and DAC chip-select idle before the pins become outputs */
    gpio_set(GPIOB_BASE, 9, false);
    gpio_mode(GPIOB_BASE, 9, GPIO_MODE_OUTPUT, GPIO_PULL_DOWN);
    gpio_set(GPIOB_BASE, 12, true);
    gpio_mode(GPIOB_BASE, 12, GPIO_MODE_OUTPUT, GPIO_PULL_NONE);
    gpio_set(GPIOC_BASE, 13, true); /* LED off */
    gpio_mode(GPIOC_BASE, 13, GPIO_MODE_OUTPUT, GPIO_PULL_NONE);
    gpio_mode(GPIOB_BASE, 4, GPIO_MODE_INPUT, GPIO_PULL_UP);
    gpio_mode(GPIOB_BASE, 5, GPIO_MODE_INPUT, GPIO_PULL_UP);
}

static void encoder_init(void)
{
    gpio_af(GPIOA_BASE, 5, 1); /* TIM2_CH1 */
    gpio_af(GPIOB_BASE, 3, 1); /* TIM2_CH2 */
    gpio_af(GPIOA_BASE, 0, 2); /* TIM5_CH1 */
    gpio_af(GPIOA_BASE, 1, 2); /* TIM5_CH2 */
    uint32_t ccmr1 = TIM_CCMR1_CC1S_TI1 | TIM_CCMR1_IC1F(ENC_FILTER) | TIM_CCMR1_CC2S_TI2 |
                     TIM_CCMR1_IC2F(ENC_FILTER);
    /* TIM2: quadrature, counting both edges of both channels (4X) */
    TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
    TIM_CCMR1(TIM2_BASE) = ccmr1;
    TIM_CCER(TIM2_BASE) = 0; /* non-inverted */
    TIM_SMCR(TIM2_BASE) = TIM_SMCR_SMS_ENCODER3;
    TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    /* TIM5: free-running time base; CH1/CH2 capture both edges; CH4 compare = the tick */
    TIM_PSC(TIM5_BASE) = 0;
    TIM_ARR(TIM5_BASE) = 0xFFFFFFFFu;
    TIM_CCMR1(TIM5_BASE) = ccmr1;
    TIM_CCMR2(TIM5_BASE) = 0; /* CH4 output compare, frozen: flag only */
    TIM_CCER(TIM5_BASE) = TIM_CCER_CC1E | TIM_CCER_CC1P | TIM_CCER_CC1NP | TIM_CCER_CC2E |
                          TIM_CCER_CC2P | TIM_CCER_CC2NP;
    TIM_EGR(TIM5_BASE) = TIM_EGR_UG;
    TIM_SR(TIM5_BASE) = 0;
    TIM_CR1(TIM5_BASE) = TIM_CR1_CEN;
    nvic_enable(IRQ_TIM5, PRIO_TICK);
}

static void adc_init(void)
{
    gpio_mode(GPIOB_BASE, 0, GPIO_MODE_ANALOG, GPIO_PULL_NONE);
    ADC_CCR = ADC_CCR_ADCPRE_DIV4;   /* 25 MHz ADC clock */
    ADC_SMPR2(ADC1_BASE) = 7u << 24; /* channel 8: 480 cycles, 19.7 us per conversion */
    ADC_SQR1(ADC1_BASE) = 0;         /* one conversion */
    ADC_SQR3(ADC1_BASE) = 8u;        /* channel 8 */
    ADC_CR1(ADC1_BASE) = 0;          /* 12 bits */
    ADC_CR2(ADC1_BASE) = ADC_CR2_ADON | ADC_CR2_CONT;
    ADC_CR2(ADC1_BASE) |= ADC_CR2_SWSTART; /* continuous: DR always holds the latest */
}

static void spi_init(void)
{
    gpio_af(GPIOB_BASE, 13, 5); /* SPI2_SCK */
    gpio_af(GPIOB_BASE, 15, 5); /* SPI2_MOSI */
    /* master, 50 MHz / 4 = 12.5 MHz, mode 0, 16-bit frames, software NSS */
    SPI_CR1(SPI2_BASE) = SPI_CR1_MSTR | SPI_CR1_BR_DIV4 | SPI_CR1_SSM | SPI_CR1_SSI | SPI_CR1_DFF16;
    SPI_CR1(SPI2_BASE) |= SPI_CR1_SPE;
}

static void usart_init(void)
{
    gpio_af(GPIOA_BASE, 9, 7);
    gpio_af(GPIOA_BASE, 10, 7);
    GPIO_PUPDR(GPIOA_BASE) |= GPIO_PULL_UP << (2u * 10u); /* idle high on a loose RX */
    USART_BRR(USART1_BASE) = (PCLK2_HZ + HBFW_BAUD / 2u) / HBFW_BAUD; /* oversampling by 16 */
    USART_CR2(USART1_BASE) = 0;
    USART_CR3(USART1_BASE) = 0;
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    nvic_enable(IRQ_USART1, PRIO_USART);
}

_Static_assert((PCLK2_HZ / HBFW_BAUD) >= 16u, "USART1 cannot reach HBFW_BAUD with oversampling by 16");
_Static_assert(((PCLK2_HZ + HBFW_BAUD / 2u) / HBFW_BAUD) * HBFW_BAUD - PCLK2_HZ < PCLK2_HZ / 100u ||
                   PCLK2_HZ - ((PCLK2_HZ + HBFW_BAUD / 2u) / HBFW_BAUD) * HBFW_BAUD < PCLK2_HZ / 100u,
               "HBFW_BAUD is more than 1 % off what USART1 can make from PCLK2");

static void iwdg_init(void)
{
    IWDG_KR = 0x5555u; /* unlock PR and RLR */
    IWDG_PR = 3u;      /* LSI / 32: ~1 ms per count */
    IWDG_RLR = IWDG_RELOAD_MS;
    IWDG_KR = 0xAAAAu;
    IWDG_KR = 0xCCCCu; /* start */
}

/* --- the HAL --------------------------------------------------------------------- */

uint32_t hal_timer_now(void *hal)
{
    (void)hal;
    return TIM_CNT(TIM5_BASE);
}

void hal_read_encoder(void *hal, hal_encoder_t *out)
{
    (void)hal;
    uint32_t count = 0;
    /* one consistent snapshot: capture registers, count, and no new capture in between
     * (reading CCRx clears CCxIF); an edge during the snapshot makes it start over */
    for (int tries = 0; tries < 4; tries++) {
        uint32_t sr = TIM_SR(TIM5_BASE);
        if (sr & TIM_SR_CC1IF) {
            cap_a = TIM_CCR1(TIM5_BASE);
            have_a = true;
        }
        if (sr & TIM_SR_CC2IF) {
            cap_b = TIM_CCR2(TIM5_BASE);
            have_b = true;
        }
        count = TIM_CNT(TIM2_BASE);
        if (!(TIM_SR(TIM5_BASE) & (TIM_SR_CC1IF | TIM_SR_CC2IF))) {
            break;
        }
    }
    uint32_t now = TIM_CNT(TIM5_BASE);
    out->count = hbfw_sdiff(count, 0);
    out->edge_count = out->count; /* no edge since the latest one, by definition */
    out->no_edge = !(have_a || have_b);
    if (have_a && have_b) {
        out->edge_t = (now - cap_a) <= (now - cap_b) ? cap_a : cap_b;
    } else {
        out->edge_t = have_a ? cap_a : cap_b;
    }
}

uint16_t hal_read_adc(void *hal)
{
    (void)hal;
    return (uint16_t)(ADC_DR(ADC1_BASE) & 0xFFFu);
}

static bool pin_high(uint32_t port, unsigned pin)
{
    return (GPIO_IDR(port) >> pin) & 1u;
}

uint32_t hal_read_lines(void *hal)
{
    (void)hal;
    uint32_t lines = 0;
    if (pin_high(GPIOB_BASE, 4) == (ESTOP_ACTIVE_HIGH != 0)) {
        lines |= HAL_LINE_ESTOP;
    }
    if (pin_high(GPIOB_BASE, 5) == (AMP_FAULT_ACTIVE_HIGH != 0)) {
        lines |= HAL_LINE_AMP_FAULT;
    }
    return lines;
}

void hal_write_dac(void *hal, int16_t code)
{
    (void)hal;
    uint16_t offset_binary = (uint16_t)((uint16_t)code ^ 0x8000u);
    gpio_set(GPIOB_BASE, 12, false);
    SPI_DR(SPI2_BASE) = offset_binary;
    while (!(SPI_SR(SPI2_BASE) & SPI_SR_TXE)) {
    }
    while (SPI_SR(SPI2_BASE) & SPI_SR_BSY) {
    }
    gpio_set(GPIOB_BASE, 12, true); /* the DAC updates on /CS rising */
}

void hal_write_enable(void *hal, bool on)
{
    (void)hal;
    gpio_set(GPIOB_BASE, 9, on);
}

void hal_tick_start(void *hal, uint32_t period_ticks)
{
    (void)hal;
    tick_period = period_ticks;
    tick_last_t = TIM_CNT(TIM5_BASE);
    tick_next = tick_last_t + period_ticks;
    TIM_CCR4(TIM5_BASE) = tick_next;
    TIM_SR(TIM5_BASE) = ~TIM_SR_CC4IF; /* rc_w0: clear CC4IF only */
    ticking = true;
    TIM_DIER(TIM5_BASE) |= TIM_DIER_CC4IE;
    gpio_set(GPIOC_BASE, 13, false);
}

void hal_tick_stop(void *hal)
{
    (void)hal;
    TIM_DIER(TIM5_BASE) &= ~TIM_DIER_CC4IE;
    TIM_SR(TIM5_BASE) = ~TIM_SR_CC4IF;
    ticking = false;
    gpio_set(GPIOC_BASE, 13, true);
}

void hal_tx_kick(void *hal)
{
    (void)hal;
    USART_CR1(USART1_BASE) |= USART_CR1_TXEIE;
}

/* --- interrupts ------------------------------------------------------------------- */

void TIM5_IRQHandler(void);
void TIM5_IRQHandler(void)
{
    if (!(TIM_SR(TIM5_BASE) & TIM_SR_CC4IF)) {
        return;
    }
    TIM_SR(TIM5_BASE) = ~TIM_SR_CC4IF;
    if (!ticking) {
        return;
    }
    hbfw_tick(&fw);
    tick_last_t = TIM_CNT(TIM5_BASE);
    /* schedule the next tick; if it is already due, skip to the next future one */
    uint32_t next = tick_next + tick_period;
    while (hbfw_sdiff(next, TIM_CNT(TIM5_BASE)) <= 0) {
        hbfw_note_overrun(&fw);
        next += tick_period;
    }
    tick_next = next;
    TIM_CCR4(TIM5_BASE) = next;
}

void USART1_IRQHandler(void);
void USART1_IRQHandler(void)
{
    uint32_t sr = USART_SR(USART1_BASE);
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t b = (uint8_t)USART_DR(USART1_BASE); /* SR then DR also clears ORE */
        uint32_t head = rx_head;
        if (head - rx_tail < RX_RING) {
            rx_ring[head % RX_RING] = b;
            atomic_signal_fence(memory_order_release);
            rx_head = head + 1u;
        } else {
            rx_overflow++;
        }
    }
    if ((USART_CR1(USART1_BASE) & USART_CR1_TXEIE) && (sr & USART_SR_TXE)) {
        int b = hbfw_tx_pop(&fw);
        if (b < 0) {
            USART_CR1(USART1_BASE) &= ~USART_CR1_TXEIE;
        } else {
            USART_DR(USART1_BASE) = (uint32_t)b;
        }
    }
}

/* --- main ---------------------------------------------------------------------------- */

static const hbfw_board_t board = {
    .name = BOARD_NAME,
    .timer_hz = TIMER_HZ,
    .timer_bits = 32,
    .min_period_ticks = BOARD_MIN_PERIOD_TICKS,
    .counts_num = BOARD_COUNTS_NUM,
    .counts_den = BOARD_COUNTS_DEN,
    .dac_bits = BOARD_DAC_BITS,
    .dac_full_scale_uv = BOARD_DAC_FULL_SCALE_UV,
    .adc_bits = BOARD_ADC_BITS,
    .adc_min_uv = BOARD_ADC_MIN_UV,
    .adc_max_uv = BOARD_ADC_MAX_UV,
    .torque_unm_per_v = BOARD_TORQUE_UNM_PER_V,
    .transducer_unm_per_v = BOARD_TRANSDUCER_UNM_PER_V,
    .capabilities = HBFW_CAP_EDGE_CAPTURE | HBFW_CAP_ADC | HBFW_CAP_ENABLE | HBFW_CAP_ESTOP |
                    HBFW_CAP_AMP_FAULT,
};

int main(void)
{
    clock_init();
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN | RCC_AHB1ENR_GPIOCEN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_TIM5EN | RCC_APB1ENR_SPI2EN;
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN | RCC_APB2ENR_ADC1EN;
    outputs_init();
    spi_init();
    adc_init();
    encoder_init();
    hbfw_init(&fw, &board, 0); /* writes DAC 0 and enable off */
    usart_init();
    iwdg_init();

    for (;;) {
        /* feed received bytes to the core, with the tick masked */
        while (rx_tail != rx_head) {
            uint32_t tail = rx_tail;
            atomic_signal_fence(memory_order_acquire);
            uint8_t b = rx_ring[tail % RX_RING];
            rx_tail = tail + 1u;
            uint32_t old = basepri_raise(PRIO_TICK);
            hbfw_rx_byte(&fw, b);
            basepri_restore(old);
        }
        /* refresh the MCU watchdog while the main loop runs and, when streaming, the tick
         * runs too: a tick more than 4 periods overdue stops the refresh, and the reset
         * that follows drops the enable line (a dead tick would hold the outputs) */
        if (!ticking || TIM_CNT(TIM5_BASE) - tick_last_t < 4u * tick_period) {
            IWDG_KR = 0xAAAAu;
        }
    }
}
