//! MCP4802 dual 8-bit DAC on SPI (Microchip MCP4802/4812/4822 datasheet, "Write Command
//! Register"): one 16-bit word per channel, MSB first, SPI mode 0,
//!
//! | bit   | 15   | 14 | 13  | 12    | 11–4     | 3–0 |
//! |-------|------|----|-----|-------|----------|-----|
//! | field | A/B  | –  | GA  | SHDN  | D7–D0    | –   |
//!
//! A/B: 0 writes DAC A, 1 DAC B. GA: 1 is gain ×1 (V_out = 2.048 V · D/256), 0 is ×2. SHDN: 1 is
//! active, 0 shuts the channel down (output high impedance, ~500 kΩ to ground). The word takes
//! effect when CS rises if LDAC is tied low, which the board profiles assume.

use bedside_runtime::hal::{DeviceRole, ErrorKind, HalError, HalResult};
use bedside_runtime::wheels::{Wheel, WheelPair};
use embedded_hal::spi::{Error as _, Operation, SpiDevice};
use serde::{Deserialize, Serialize};

use crate::BACKEND;
use crate::motors::{SpeedOutput, quantise};

/// A DAC channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DacChannel {
    A,
    B,
}

/// The output amplifier's gain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gain {
    /// Full scale 2.048 V.
    X1,
    /// Full scale 4.096 V (needs V_DD above that).
    X2,
}

/// The 16-bit write command for one channel.
pub fn word(channel: DacChannel, gain: Gain, active: bool, code: u8) -> u16 {
    let ab = match channel {
        DacChannel::A => 0,
        DacChannel::B => 1 << 15,
    };
    let ga = match gain {
        Gain::X1 => 1 << 13,
        Gain::X2 => 0,
    };
    let shdn = if active { 1 << 12 } else { 0 };
    ab | ga | shdn | (u16::from(code) << 4)
}

/// The DAC code for a drive magnitude in [0, 1]: 0 to 255, the paper's 8-bit speed command.
pub fn code(magnitude: f64) -> u8 {
    quantise(magnitude, 255) as u8
}

/// A failed write, keeping the SPI bus's own error (embedded-hal drivers are generic over it;
/// it need not be a `std::error::Error`, so it is reached by matching, not through `source()`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Error<E: std::fmt::Debug> {
    #[error("SPI write failed: {0:?}")]
    Bus(E),
}

/// Both motors' speed voltages from one MCP4802.
pub struct Mcp4802<S> {
    spi: S,
    channels: WheelPair<DacChannel>,
    gain: Gain,
}

impl<S: SpiDevice + Send> Mcp4802<S> {
    /// Opens the DAC and writes zero to both channels.
    pub fn new(spi: S, channels: WheelPair<DacChannel>, gain: Gain) -> HalResult<Self> {
        let mut dac = Self {
            spi,
            channels,
            gain,
        };
        dac.zero()?;
        Ok(dac)
    }

    /// Writes one wheel's channel.
    pub fn write(&mut self, wheel: Wheel, active: bool, code: u8) -> Result<(), Error<S::Error>> {
        let w = word(*self.channels.get(wheel), self.gain, active, code);
        self.spi
            .transaction(&mut [Operation::Write(&w.to_be_bytes())])
            .map_err(Error::Bus)
    }

    /// Writes both wheels even when the first write fails; returns the first error, as the
    /// runtime's [`HalError`] naming the wheel.
    fn write_both(&mut self, active: bool, codes: WheelPair<u8>) -> HalResult<()> {
        let mut write = |wheel| {
            self.write(wheel, active, *codes.get(wheel))
                .map_err(|Error::Bus(e)| {
                    HalError::new(
                        DeviceRole::Motors,
                        BACKEND,
                        ErrorKind::Io,
                        format!("MCP4802 {wheel} channel: SPI write failed: {:?}", e.kind()),
                    )
                })
        };
        let left = write(Wheel::Left);
        let right = write(Wheel::Right);
        left.and(right)
    }
}

impl<S: SpiDevice + Send> SpeedOutput for Mcp4802<S> {
    fn set(&mut self, magnitude: WheelPair<f64>) -> HalResult<()> {
        self.write_both(true, magnitude.map(code))
    }

    fn shutdown(&mut self) -> HalResult<()> {
        let zero = self.zero();
        self.write_both(false, WheelPair::splat(0)).and(zero)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::spi::{Mock, Transaction as T};

    fn write(word: u16) -> Vec<T<u8>> {
        vec![
            T::transaction_start(),
            T::write_vec(word.to_be_bytes().to_vec()),
            T::transaction_end(),
        ]
    }

    #[test]
    fn words_carry_channel_gain_shutdown_and_data() {
        assert_eq!(
            word(DacChannel::A, Gain::X1, true, 0xFF),
            0b0011_1111_1111_0000
        );
        assert_eq!(
            word(DacChannel::B, Gain::X1, true, 0x80),
            0b1011_1000_0000_0000
        );
        assert_eq!(
            word(DacChannel::A, Gain::X2, true, 0x01),
            0b0001_0000_0001_0000
        );
        assert_eq!(
            word(DacChannel::B, Gain::X1, false, 0),
            0b1010_0000_0000_0000
        );
        assert_eq!(code(1.0), 255);
        assert_eq!(code(0.5), 128);
        assert_eq!(code(0.0), 0);
    }

    #[test]
    fn the_dac_starts_at_zero_then_writes_each_wheel_on_its_channel() {
        // Left on B, right on A, gain ×1.
        let expected = [
            write(0xB000), // open: B active, 0
            write(0x3000), // open: A active, 0
            write(0xBFF0), // left 1.0 → B 255
            write(0x3400), // right 0.25 → A 64
        ]
        .concat();
        let mut spi = Mock::new(&expected);
        let mut dac = Mcp4802::new(
            spi.clone(),
            WheelPair::new(DacChannel::B, DacChannel::A),
            Gain::X1,
        )
        .unwrap();
        dac.set(WheelPair::new(1.0, 0.25)).unwrap();
        spi.done();
    }

    #[test]
    fn a_bus_failure_comes_back_as_the_bus_error_and_as_an_io_error_naming_the_wheel() {
        use embedded_hal::spi::ErrorKind as Bus;
        // Built in place: `new` would fail on its first write.
        let mut dac = Mcp4802 {
            spi: Failing,
            channels: WheelPair::new(DacChannel::A, DacChannel::B),
            gain: Gain::X1,
        };
        assert_eq!(dac.write(Wheel::Left, true, 0), Err(Error::Bus(Bus::Other)));
        let err = dac.set(WheelPair::splat(0.5)).unwrap_err();
        assert_eq!(err.kind, ErrorKind::Io);
        assert!(
            err.message
                .contains("MCP4802 left channel: SPI write failed: Other"),
            "{err}"
        );
    }

    /// An SPI device whose every transfer fails.
    struct Failing;
    impl embedded_hal::spi::ErrorType for Failing {
        type Error = embedded_hal::spi::ErrorKind;
    }
    impl SpiDevice for Failing {
        fn transaction(&mut self, _: &mut [Operation<'_, u8>]) -> Result<(), Self::Error> {
            Err(embedded_hal::spi::ErrorKind::Other)
        }
    }

    #[test]
    fn shutdown_zeroes_then_shuts_both_channels_down() {
        let expected = [
            write(0x3000),
            write(0xB000),
            write(0x3000), // shutdown: zero first
            write(0xB000),
            write(0x2000), // then SHDN = 0 on both
            write(0xA000),
        ]
        .concat();
        let mut spi = Mock::new(&expected);
        let mut dac = Mcp4802::new(
            spi.clone(),
            WheelPair::new(DacChannel::A, DacChannel::B),
            Gain::X1,
        )
        .unwrap();
        dac.shutdown().unwrap();
        spi.done();
    }
}
