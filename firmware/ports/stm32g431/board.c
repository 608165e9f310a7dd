/*
 * The board port: STM32G431 at 170 MHz (HSI16 -> PLL), the ADXL355 on SPI1 (mode 0, CS PA4),
 * the AS5047P on SPI2 (mode 1, 16-bit frames as two bytes, CS PB12), the ADXL355 DRDY on PA0:
 * TIM2 channel 1 input capture latches the timestamp in hardware at the edge (TIM2 free-running
 * at 10 MHz) and EXTI line 0 on the same pin is the data-ready interrupt; USART2 (PA2/PA3,
 * 3 Mbaud) and FDCAN1 (PA11/PA12, 1 Mbit/s nominal, 5 Mbit/s data, Tx FIFO mode) carry the
 * protocol. RIG_BOARD_LINK_CAN selects the link the node sends on (default: CAN FD); commands
 * are taken from both. Builds and links here; it has not run on hardware.
 */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "rig_link.h"
#include "rig_node.h"
#include "rig_sensors.h"

#ifndef RIG_BOARD_LINK_CAN
#define RIG_BOARD_LINK_CAN 1
#endif
#ifndef RIG_BOARD_NODE_ID
#define RIG_BOARD_NODE_ID 1u
#endif
#define SYSCLK_HZ 170000000u
#define TICK_HZ 10000000u

#define REG(a) (*(volatile uint32_t *)(a))
#define REG8(a) (*(volatile uint8_t *)(a))
/* RCC */
#define RCC 0x40021000u
#define RCC_CR REG(RCC + 0x00u)
#define RCC_CFGR REG(RCC + 0x08u)
#define RCC_PLLCFGR REG(RCC + 0x0Cu)
#define RCC_AHB2ENR REG(RCC + 0x4Cu)
#define RCC_APB1ENR1 REG(RCC + 0x58u)
#define RCC_APB2ENR REG(RCC + 0x60u)
#define RCC_CCIPR REG(RCC + 0x88u)
#define FLASH_ACR REG(0x40022000u)
#define FLASH_KEYR REG(0x40022000u + 0x08u)
#define FLASH_SR REG(0x40022000u + 0x10u)
#define FLASH_CR REG(0x40022000u + 0x14u)
#define PWR_CR5 REG(0x40007000u + 0x80u)
/* GPIO */
#define GPIOA 0x48000000u
#define GPIOB 0x48000400u
#define GPIO_MODER(p) REG((p) + 0x00u)
#define GPIO_OSPEEDR(p) REG((p) + 0x08u)
#define GPIO_PUPDR(p) REG((p) + 0x0Cu)
#define GPIO_BSRR(p) REG((p) + 0x18u)
#define GPIO_AFRL(p) REG((p) + 0x20u)
#define GPIO_AFRH(p) REG((p) + 0x24u)
/* SPI */
#define SPI1 0x40013000u
#define SPI2 0x40003800u
#define SPI_CR1(s) REG((s) + 0x00u)
#define SPI_CR2(s) REG((s) + 0x04u)
#define SPI_SR(s) REG((s) + 0x08u)
#define SPI_DR8(s) REG8((s) + 0x0Cu)
/* TIM2, EXTI, SYSCFG */
#define TIM2 0x40000000u
#define TIM_CR1 REG(TIM2 + 0x00u)
#define TIM_EGR REG(TIM2 + 0x14u)
#define TIM_CCMR1 REG(TIM2 + 0x18u)
#define TIM_CCER REG(TIM2 + 0x20u)
#define TIM_CNT REG(TIM2 + 0x24u)
#define TIM_PSC REG(TIM2 + 0x28u)
#define TIM_ARR REG(TIM2 + 0x2Cu)
#define TIM_CCR1 REG(TIM2 + 0x34u)
#define EXTI_IMR1 REG(0x40010400u + 0x00u)
#define EXTI_RTSR1 REG(0x40010400u + 0x08u)
#define EXTI_PR1 REG(0x40010400u + 0x14u)
#define SYSCFG_EXTICR1 REG(0x40010000u + 0x08u)
#define NVIC_ISER0 REG(0xE000E100u)
#define NVIC_ICER0 REG(0xE000E180u)
#define EXTI0_IRQ 6u
/* USART2 */
#define USART2 0x40004400u
#define USART_CR1 REG(USART2 + 0x00u)
#define USART_BRR REG(USART2 + 0x0Cu)
#define USART_ISR REG(USART2 + 0x1Cu)
#define USART_RDR REG(USART2 + 0x24u)
#define USART_TDR REG(USART2 + 0x28u)
/* FDCAN1 and its message RAM (RM0440 44.3.3: fixed layout) */
#define FDCAN1 0x40006400u
#define FDCAN_DBTP REG(FDCAN1 + 0x0Cu)
#define FDCAN_CCCR REG(FDCAN1 + 0x18u)
#define FDCAN_NBTP REG(FDCAN1 + 0x1Cu)
#define FDCAN_PSR REG(FDCAN1 + 0x44u)
#define FDCAN_RXGFC REG(FDCAN1 + 0x80u)
#define FDCAN_RXF0S REG(FDCAN1 + 0x90u)
#define FDCAN_RXF0A REG(FDCAN1 + 0x94u)
#define FDCAN_TXBC REG(FDCAN1 + 0xC0u)
#define FDCAN_TXFQS REG(FDCAN1 + 0xC4u)
#define FDCAN_TXBAR REG(FDCAN1 + 0xCCu)
#define SRAMCAN 0x4000A400u
#define SRAMCAN_RXF0 (SRAMCAN + 0x0B0u)
#define SRAMCAN_TXB (SRAMCAN + 0x278u)
#define SRAMCAN_ELEM 72u /* 18 words: 2 header + 64 data bytes */

static rig_node_t node;
static rig_sensors_t sensors;
static rig_uart_link_t ulink;
static rig_can_link_t clink;

/* ------------------------------------------------------------------ clock */

static void clock_init(void)
{
    RCC_APB1ENR1 |= 1u << 28;               /* PWR */
    PWR_CR5 &= ~(1u << 8);                  /* range 1 boost: 170 MHz */
    FLASH_ACR = 4u | 1u << 8 | 1u << 9 | 1u << 10; /* 4 wait states, prefetch, caches */
    while ((FLASH_ACR & 0xFu) != 4u) {
    }
    RCC_CR |= 1u << 8; /* HSI16 */
    while ((RCC_CR & (1u << 10)) == 0u) {
    }
    /* HSI16 / M=4 * N=85 / R=2 = 170 MHz */
    RCC_PLLCFGR = 2u | (4u - 1u) << 4 | 85u << 8 | 1u << 24;
    RCC_CR |= 1u << 24;
    while ((RCC_CR & (1u << 25)) == 0u) {
    }
    RCC_CFGR = (RCC_CFGR & ~3u) | 3u;
    while (((RCC_CFGR >> 2) & 3u) != 3u) {
    }
    RCC_AHB2ENR |= 3u;                                         /* GPIOA, GPIOB */
    RCC_APB1ENR1 |= 1u << 0 | 1u << 14 | 1u << 17 | 1u << 25; /* TIM2, SPI2, USART2, FDCAN */
    RCC_APB2ENR |= 1u << 0 | 1u << 12;                         /* SYSCFG, SPI1 */
    RCC_CCIPR = (RCC_CCIPR & ~(3u << 24)) | 2u << 24;          /* FDCAN kernel clock: PCLK1 */
}

static void pin_af(uint32_t port, unsigned pin, unsigned af)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2 * pin))) | 2u << (2 * pin);
    GPIO_OSPEEDR(port) |= 3u << (2 * pin);
    if (pin < 8u) {
        GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4 * pin))) | af << (4 * pin);
    } else {
        GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4 * (pin - 8u)))) | af << (4 * (pin - 8u));
    }
}

static void pin_out(uint32_t port, unsigned pin, bool level)
{
    GPIO_BSRR(port) = level ? 1u << pin : 1u << (pin + 16u);
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2 * pin))) | 1u << (2 * pin);
}

/* ------------------------------------------------------------------ SPI HAL */

typedef struct {
    uint32_t spi;
    uint32_t cs_port;
    unsigned cs_pin;
} spi_dev_t;

static bool spi_xfer(void *ctx, const uint8_t *tx, uint8_t *rx, size_t n)
{
    const spi_dev_t *d = ctx;
    GPIO_BSRR(d->cs_port) = 1u << (d->cs_pin + 16u); /* CS low */
    for (size_t i = 0; i < n; i++) {
        uint32_t guard = 10000u;
        while ((SPI_SR(d->spi) & 2u) == 0u) { /* TXE */
            if (--guard == 0u) {
                GPIO_BSRR(d->cs_port) = 1u << d->cs_pin;
                return false;
            }
        }
        SPI_DR8(d->spi) = tx[i];
        guard = 10000u;
        while ((SPI_SR(d->spi) & 1u) == 0u) { /* RXNE */
            if (--guard == 0u) {
                GPIO_BSRR(d->cs_port) = 1u << d->cs_pin;
                return false;
            }
        }
        uint8_t b = SPI_DR8(d->spi);
        if (rx != NULL) {
            rx[i] = b;
        }
    }
    while (SPI_SR(d->spi) & (1u << 7)) { /* BSY */
    }
    GPIO_BSRR(d->cs_port) = 1u << d->cs_pin; /* CS high */
    return true;
}

static const spi_dev_t adxl_dev = {SPI1, GPIOA, 4};
static const spi_dev_t enc_dev = {SPI2, GPIOB, 12};

static void spi_init(uint32_t spi, bool mode1)
{
    /* master, software NSS, 170 MHz / 32 = 5.3 MHz (ADXL355: 10 MHz max; AS5047P: 10 MHz), 8-bit */
    SPI_CR1(spi) = (mode1 ? 1u : 0u) | 1u << 2 | 4u << 3 | 1u << 8 | 1u << 9;
    SPI_CR2(spi) = 7u << 8 | 1u << 12;
    SPI_CR1(spi) |= 1u << 6;
}

/* ------------------------------------------------------------------ timestamp, data-ready */

static uint32_t clock_now(void *ctx)
{
    (void)ctx;
    return TIM_CNT;
}

void EXTI0_IRQHandler(void)
{
    EXTI_PR1 = 1u;
    rig_node_data_ready(&node, TIM_CCR1); /* latched by the capture at the DRDY edge */
}

static void drdy_irq(void *ctx, bool on)
{
    (void)ctx;
    if (on) {
        NVIC_ISER0 = 1u << EXTI0_IRQ;
    } else {
        NVIC_ICER0 = 1u << EXTI0_IRQ;
        __asm__ volatile("dsb\n isb");
    }
}

static void timer_init(void)
{
    TIM_PSC = SYSCLK_HZ / TICK_HZ - 1u;
    TIM_ARR = 0xFFFFFFFFu;
    TIM_CCMR1 = 1u;       /* CC1S = TI1: input capture */
    TIM_CCER = 1u;        /* CC1E, rising edge */
    TIM_EGR = 1u;
    TIM_CR1 = 1u;
    pin_af(GPIOA, 0, 1);  /* PA0 = TIM2_CH1 (AF1); EXTI0 sees the same pin */
    SYSCFG_EXTICR1 &= ~0xFu;
    EXTI_RTSR1 |= 1u;
    EXTI_IMR1 |= 1u;
}

/* ------------------------------------------------------------------ USART2 */

static size_t uart_write(void *ctx, const uint8_t *d, size_t n)
{
    (void)ctx;
    size_t k = 0;
    while (k < n && (USART_ISR & (1u << 7))) {
        USART_TDR = d[k++];
    }
    return k;
}

static size_t uart_read(void *ctx, uint8_t *d, size_t n)
{
    (void)ctx;
    size_t k = 0;
    while (k < n && (USART_ISR & (1u << 5))) {
        d[k++] = (uint8_t)USART_RDR;
    }
    return k;
}

static void usart_init(void)
{
    pin_af(GPIOA, 2, 7);
    pin_af(GPIOA, 3, 7);
    USART_BRR = (SYSCLK_HZ + 1500000u) / 3000000u; /* 3 Mbaud (57: +0.6 %) */
    USART_CR1 = 1u << 2 | 1u << 3 | 1u;
}

/* ------------------------------------------------------------------ FDCAN1 */

static bool can_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    (void)ctx;
    if ((FDCAN_TXFQS & (1u << 21)) || (FDCAN_PSR & (1u << 7))) { /* Tx FIFO full, or bus-off */
        return false;
    }
    uint32_t put = (FDCAN_TXFQS >> 16) & 3u;
    volatile uint32_t *e = (volatile uint32_t *)(SRAMCAN_TXB + put * SRAMCAN_ELEM);
    e[0] = 1u << 30 | (id & 0x1FFFFFFFu); /* XTD */
    uint32_t dlc = len == 64u ? 15u : 8u;
    e[1] = (len == 64u ? (1u << 21 | 1u << 20) : 0u) | dlc << 16; /* FDF, BRS for CAN FD */
    for (uint32_t w = 0; w < len / 4u; w++) {
        e[2 + w] = (uint32_t)data[4 * w] | (uint32_t)data[4 * w + 1] << 8 | (uint32_t)data[4 * w + 2] << 16 |
                   (uint32_t)data[4 * w + 3] << 24;
    }
    FDCAN_TXBAR = 1u << put;
    return true;
}

static void can_poll(void)
{
    while (FDCAN_RXF0S & 0xFu) {
        uint32_t get = (FDCAN_RXF0S >> 8) & 3u;
        const volatile uint32_t *e = (const volatile uint32_t *)(SRAMCAN_RXF0 + get * SRAMCAN_ELEM);
        uint32_t r0 = e[0], r1 = e[1];
        bool xtd = (r0 >> 30) & 1u;
        uint32_t id = xtd ? (r0 & 0x1FFFFFFFu) : ((r0 >> 18) & 0x7FFu);
        static const uint8_t dlc_len[16] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64};
        uint8_t len = dlc_len[(r1 >> 16) & 0xFu];
        uint8_t data[64];
        for (uint32_t w = 0; w < (len + 3u) / 4u; w++) {
            uint32_t v = e[2 + w];
            for (uint32_t b = 0; b < 4u && 4u * w + b < len; b++) {
                data[4 * w + b] = (uint8_t)(v >> (8 * b));
            }
        }
        FDCAN_RXF0A = get;
        bool remote = (r0 >> 29) & 1u;
        if (!remote) {
            rig_node_feed_can(&node, id, xtd, data, len, TIM_CNT);
        }
    }
}

static void fdcan_init(void)
{
    pin_af(GPIOA, 11, 9);
    pin_af(GPIOA, 12, 9);
    FDCAN_CCCR |= 1u; /* INIT */
    while ((FDCAN_CCCR & 1u) == 0u) {
    }
    FDCAN_CCCR |= 1u << 1;            /* CCE */
    FDCAN_CCCR |= 1u << 8 | 1u << 9;  /* FDOE, BRSE */
    /* nominal 1 Mbit/s: 170 MHz / 10 = 17 tq (1 + 13 + 3), SJW 3 */
    FDCAN_NBTP = (3u - 1u) << 25 | (10u - 1u) << 16 | (13u - 1u) << 8 | (3u - 1u);
    /* data 5 Mbit/s: 170 MHz / 1 = 34 tq (1 + 25 + 8), SJW 8 */
    FDCAN_DBTP = (1u - 1u) << 16 | (25u - 1u) << 8 | (8u - 1u) << 4 | (8u - 1u);
    FDCAN_TXBC &= ~(1u << 24);        /* Tx FIFO mode: frames of one identifier stay in order */
    FDCAN_RXGFC = 0u;                 /* non-matching frames (all) into Rx FIFO 0 */
    FDCAN_CCCR &= ~1u;
}

/* ------------------------------------------------------------------ calibration store (flash) */

/* The last 2 KB page of the 128 KB flash (page 63), kept out of the image by the linker script
 * (region CALIB). RM0440 3.3.6-3.3.8: unlock with the two keys, erase the page (PER, PNB, STRT),
 * program 64-bit double words (PG; two word writes, low then high), lock again. Code runs from
 * this same single-bank flash, so the CPU stalls on fetches during the erase (~22 ms): the node
 * calls the store only while not streaming (rig_hal.h). */
extern const uint8_t _calib_start[];
#define CAL_PAGE 63u
#define FLASH_SR_BSY (1u << 16)
#define FLASH_SR_ERRORS 0xC3FAu /* OPTVERR RDERR FASTERR MISERR PGSERR SIZERR PGAERR WRPERR PROGERR OPERR */
#define FLASH_SR_EOP 1u
#define FLASH_CR_PG 1u
#define FLASH_CR_PER (1u << 1)
#define FLASH_CR_STRT (1u << 16)
#define FLASH_CR_LOCK (1u << 31)
#define FLASH_ACR_DCEN (1u << 10)
#define FLASH_ACR_DCRST (1u << 12)

static bool flash_wait(void)
{
    while (FLASH_SR & FLASH_SR_BSY) {
    }
    uint32_t err = FLASH_SR & FLASH_SR_ERRORS;
    FLASH_SR = err | FLASH_SR_EOP; /* write 1 to clear */
    return err == 0u;
}

static bool cal_read(void *ctx, uint8_t *data, size_t n)
{
    (void)ctx;
    if (n > 2048u) {
        return false;
    }
    memcpy(data, _calib_start, n); /* erased flash reads 0xFF: no magic, ignored by the node */
    return true;
}

static bool cal_write(void *ctx, const uint8_t *data, size_t n)
{
    (void)ctx;
    if (n > 2048u || n % 8u != 0u) {
        return false;
    }
    if (FLASH_CR & FLASH_CR_LOCK) {
        FLASH_KEYR = 0x45670123u;
        FLASH_KEYR = 0xCDEF89ABu;
    }
    (void)flash_wait(); /* clear what an earlier operation left */
    FLASH_CR = FLASH_CR_PER | CAL_PAGE << 3;
    FLASH_CR |= FLASH_CR_STRT;
    bool ok = flash_wait();
    FLASH_CR = FLASH_CR_PG;
    for (size_t i = 0; ok && i < n; i += 8u) {
        volatile uint32_t *dst = (volatile uint32_t *)(uintptr_t)(_calib_start + i);
        dst[0] = rig_get_u32(data + i);
        dst[1] = rig_get_u32(data + i + 4u);
        ok = flash_wait();
    }
    FLASH_CR = FLASH_CR_LOCK;
    /* the data cache may hold the page's old contents: reset it before reading back */
    FLASH_ACR &= ~FLASH_ACR_DCEN;
    FLASH_ACR |= FLASH_ACR_DCRST;
    FLASH_ACR &= ~FLASH_ACR_DCRST;
    FLASH_ACR |= FLASH_ACR_DCEN;
    return ok && memcmp(_calib_start, data, n) == 0;
}

/* ------------------------------------------------------------------ main */

int main(void)
{
    clock_init();
    pin_out(GPIOA, 4, true);
    pin_out(GPIOB, 12, true);
    pin_af(GPIOA, 5, 5);
    pin_af(GPIOA, 6, 5);
    pin_af(GPIOA, 7, 5);
    pin_af(GPIOB, 13, 5);
    pin_af(GPIOB, 14, 5);
    pin_af(GPIOB, 15, 5);
    spi_init(SPI1, false);
    spi_init(SPI2, true);
    timer_init();
    usart_init();
    fdcan_init();

    adxl355_config_t acfg = {3, 0, 0, ADXL355_SYNC_INTERNAL};
    rig_sensors_hooks_t hooks = {drdy_irq, NULL, NULL, NULL};
    rig_spi_t acc_spi = {spi_xfer, (void *)&adxl_dev}, enc_spi = {spi_xfer, (void *)&enc_dev};
    bool sensors_ok = rig_sensors_init(&sensors, acc_spi, enc_spi, ADXL_PART_355, &acfg, hooks);

    rig_node_config_t cfg;
    rig_node_config_defaults(&cfg, RIG_BOARD_NODE_ID);
    rig_sensors_fill_info(&sensors, &cfg.info);
    rig_uart_t uart = {uart_write, uart_read, NULL};
    rig_uart_link_init(&ulink, uart);
    rig_can_t can = {can_send, NULL};
    rig_can_link_init(&clink, can, true);
    rig_clock_t clock = {clock_now, TICK_HZ, NULL};
    rig_link_t link = RIG_BOARD_LINK_CAN ? rig_can_link(&clink) : rig_uart_link(&ulink);
    rig_sensor_t sample_path = rig_sensors_sample_path(&sensors);
    if (!rig_node_init(&node, &cfg, sample_path, rig_sensors_ops(&sensors), link, clock)) {
        for (;;) {
        }
    }
    rig_store_t store = {cal_read, cal_write, NULL};
    (void)rig_node_set_store(&node, store); /* a calibration stored earlier replaces the built-in constants */
    if (sensors_ok) {
        drdy_irq(NULL, true);
    } /* else: no data-ready; STATUS keeps reporting, with no samples */

    for (;;) {
        uint8_t rx[32];
        size_t n = uart_read(NULL, rx, sizeof rx);
        if (n > 0u) {
            rig_node_feed_uart(&node, rx, n, TIM_CNT);
        }
        can_poll();
        bool busy = rig_node_poll(&node);
        rig_uart_link_drain(&ulink);
        if (!busy && n == 0u) {
            __asm__ volatile("wfi"); /* the next data-ready (or SysTick-free idle) wakes us */
        }
    }
}
