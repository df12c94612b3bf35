//! Stack high-water measurement by painting — the only `unsafe` of the
//! firmware besides what cortex-m-rt's attributes expand to.
//!
//! [`paint`] fills the free stack (from the end of `.bss`/`.uninit` up to a
//! margin below the current stack pointer) with a pattern; [`high_water`]
//! scans upwards for the first word that no longer holds it. The stack grows
//! down from `_stack_start` (top of RAM), so everything between the first
//! overwritten word and `_stack_start` has been used since the last paint.

const PATTERN: u32 = 0xDEAD_BEEF;
/// Left unpainted below the current stack pointer (the painter's own frame).
const MARGIN: usize = 256;
/// Painted at most this far below the stack pointer (keeps a paint cheap
/// enough to repeat before measured steps; far above any use seen).
const DEPTH: usize = 512 * 1024;

extern "C" {
    // Provided by cortex-m-rt's link.x.
    static _stack_start: u32;
    static __euninit: u32;
}

fn bottom() -> usize {
    (core::ptr::addr_of!(__euninit) as usize + 3) & !3
}

/// Top of the stack (initial stack pointer).
pub fn top() -> usize {
    core::ptr::addr_of!(_stack_start) as usize
}

/// Paints the unused stack below the caller's frame.
#[inline(never)]
pub fn paint() {
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = bottom().max(sp.saturating_sub(DEPTH));
    while p + MARGIN < sp {
        // SAFETY: `p` is word aligned, in RAM between the end of the static
        // data and the live stack (MARGIN bytes below the stack pointer), a
        // region nothing else owns while the firmware runs single-threaded
        // without interrupts.
        unsafe { core::ptr::write_volatile(p as *mut u32, PATTERN) };
        p += 4;
    }
}

/// Bytes of stack (measured from its top) used since the last [`paint`].
#[inline(never)]
pub fn high_water() -> usize {
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = bottom().max(sp.saturating_sub(DEPTH));
    // SAFETY: as in `paint`: aligned words of the free stack region.
    while p < sp && unsafe { core::ptr::read_volatile(p as *const u32) } == PATTERN {
        p += 4;
    }
    top() - p
}

extern "C" {
    static __sdata: u32;
    static __ebss: u32;
}

/// Static RAM (`.data` + `.bss`) in bytes, from the linker symbols.
pub fn static_ram() -> usize {
    core::ptr::addr_of!(__ebss) as usize - core::ptr::addr_of!(__sdata) as usize
}
