/*
 * Minimal STM32F411 register definitions: only what the board port uses,
 * written from the reference manual (RM0383) and the Cortex-M4 generic user
 * guide. No vendor header is used.
 */
#ifndef STM32F411_H
#define STM32F411_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))
#define REG8(addr) (*(volatile uint8_t *)(uintptr_t)(addr))

/* RCC */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04u)
#define RCC_CFGR REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40u)
#define RCC_APB2ENR REG32(RCC_BASE + 0x44u)
#define RCC_CSR REG32(RCC_BASE + 0x74u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV2 (4u << 10)
#define RCC_AHB1ENR_GPIOAEN (1u << 0)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_AHB1ENR_GPIOCEN (1u << 2)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM5EN (1u << 3)
#define RCC_APB1ENR_SPI2EN (1u << 14)
#define RCC_APB1ENR_PWREN (1u << 28)
#define RCC_APB2ENR_USART1EN (1u << 4)
#define RCC_APB2ENR_ADC1EN (1u << 8)

/* PWR */
#define PWR_CR REG32(0x40007000u)
#define PWR_CR_VOS_SCALE1 (3u << 14)

/* FLASH interface */
#define FLASH_ACR REG32(0x40023C00u)
#define FLASH_ACR_LATENCY_3WS 3u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* GPIO */
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIOC_BASE 0x40020800u
#define GPIO_MODER(p) REG32((p) + 0x00u)
#define GPIO_OTYPER(p) REG32((p) + 0x04u)
#define GPIO_OSPEEDR(p) REG32((p) + 0x08u)
#define GPIO_PUPDR(p) REG32((p) + 0x0Cu)
#define GPIO_IDR(p) REG32((p) + 0x10u)
#define GPIO_ODR(p) REG32((p) + 0x14u)
#define GPIO_BSRR(p) REG32((p) + 0x18u)
#define GPIO_AFRL(p) REG32((p) + 0x20u)
#define GPIO_AFRH(p) REG32((p) + 0x24u)
#define GPIO_MODE_INPUT 0u
#define GPIO_MODE_OUTPUT 1u
#define GPIO_MODE_AF 2u
#define GPIO_MODE_ANALOG 3u
#define GPIO_PULL_NONE 0u
#define GPIO_PULL_UP 1u
#define GPIO_PULL_DOWN 2u

/* general-purpose timers TIM2 and TIM5 (32-bit) */
#define TIM2_BASE 0x40000000u
#define TIM5_BASE 0x40000C00u
#define TIM_CR1(t) REG32((t) + 0x00u)
#define TIM_SMCR(t) REG32((t) + 0x08u)
#define TIM_DIER(t) REG32((t) + 0x0Cu)
#define TIM_SR(t) REG32((t) + 0x10u)
#define TIM_EGR(t) REG32((t) + 0x14u)
#define TIM_CCMR1(t) REG32((t) + 0x18u)
#define TIM_CCMR2(t) REG32((t) + 0x1Cu)
#define TIM_CCER(t) REG32((t) + 0x20u)
#define TIM_CNT(t) REG32((t) + 0x24u)
#define TIM_PSC(t) REG32((t) + 0x28u)
#define TIM_ARR(t) REG32((t) + 0x2Cu)
#define TIM_CCR1(t) REG32((t) + 0x34u)
#define TIM_CCR2(t) REG32((t) + 0x38u)
#define TIM_CCR4(t) REG32((t) + 0x40u)
#define TIM_CR1_CEN (1u << 0)
#define TIM_SMCR_SMS_ENCODER3 3u
#define TIM_SR_CC1IF (1u << 1)
#define TIM_SR_CC2IF (1u << 2)
#define TIM_SR_CC4IF (1u << 4)
#define TIM_DIER_CC4IE (1u << 4)
#define TIM_EGR_UG (1u << 0)
/* CCMR1: CC1S = 01 (IC1 on TI1), CC2S = 01 (IC2 on TI2), input filters */
#define TIM_CCMR1_CC1S_TI1 (1u << 0)
#define TIM_CCMR1_IC1F(f) ((uint32_t)(f) << 4)
#define TIM_CCMR1_CC2S_TI2 (1u << 8)
#define TIM_CCMR1_IC2F(f) ((uint32_t)(f) << 12)
#define TIM_CCER_CC1E (1u << 0)
#define TIM_CCER_CC1P (1u << 1)
#define TIM_CCER_CC1NP (1u << 3)
#define TIM_CCER_CC2E (1u << 4)
#define TIM_CCER_CC2P (1u << 5)
#define TIM_CCER_CC2NP (1u << 7)

/* USART1 */
#define USART1_BASE 0x40011000u
#define USART_SR(u) REG32((u) + 0x00u)
#define USART_DR(u) REG32((u) + 0x04u)
#define USART_BRR(u) REG32((u) + 0x08u)
#define USART_CR1(u) REG32((u) + 0x0Cu)
#define USART_CR2(u) REG32((u) + 0x10u)
#define USART_CR3(u) REG32((u) + 0x14u)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

/* SPI2 */
#define SPI2_BASE 0x40003800u
#define SPI_CR1(s) REG32((s) + 0x00u)
#define SPI_SR(s) REG32((s) + 0x08u)
#define SPI_DR(s) REG32((s) + 0x0Cu)
#define SPI_CR1_MSTR (1u << 2)
#define SPI_CR1_BR_DIV4 (1u << 3)
#define SPI_CR1_SPE (1u << 6)
#define SPI_CR1_SSI (1u << 8)
#define SPI_CR1_SSM (1u << 9)
#define SPI_CR1_DFF16 (1u << 11)
#define SPI_SR_TXE (1u << 1)
#define SPI_SR_BSY (1u << 7)

/* ADC1 */
#define ADC1_BASE 0x40012000u
#define ADC_SR(a) REG32((a) + 0x00u)
#define ADC_CR1(a) REG32((a) + 0x04u)
#define ADC_CR2(a) REG32((a) + 0x08u)
#define ADC_SMPR2(a) REG32((a) + 0x10u)
#define ADC_SQR1(a) REG32((a) + 0x2Cu)
#define ADC_SQR3(a) REG32((a) + 0x34u)
#define ADC_DR(a) REG32((a) + 0x4Cu)
#define ADC_CCR REG32(0x40012300u + 0x04u)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_CONT (1u << 1)
#define ADC_CR2_SWSTART (1u << 30)
#define ADC_CCR_ADCPRE_DIV4 (1u << 16)

/* independent watchdog */
#define IWDG_KR REG32(0x40003000u)
#define IWDG_PR REG32(0x40003004u)
#define IWDG_RLR REG32(0x40003008u)
#define IWDG_SR REG32(0x4000300Cu)

/* Cortex-M4 core */
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_IPR(irq) REG8(0xE000E400u + (irq))
#define SCB_VTOR REG32(0xE000ED08u)

/* interrupt numbers (RM0383 table 37) */
#define IRQ_TIM5 50u
#define IRQ_USART1 37u

#endif
