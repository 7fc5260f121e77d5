//! Counts the guest instructions qemu executes, split at marks the program sets.
//!
//! `ptzloc bench --insn-marks` marks the start and end of each measured piece of work with a
//! `write(-1, NULL, MARK)` system call (it fails with EBADF and costs nothing). This plugin sees
//! every system call; on a mark it records the instruction count so far. At exit it writes one line
//! per mark, `mark <MARK> <instructions>`, to the file named by the plugin argument `out=PATH`
//! (default stderr). Counting is by translation block: each block adds its instruction count
//! inline when it runs, so the count is exact for blocks that run to their end (all but those cut
//! by a fault or signal).
//!
//! Use: `qemu-aarch64 -plugin target/release/libptzloc_qemu_insn.so,out=counts.txt -L SYSROOT
//! ptzloc bench --insn-marks ...`. Needs a qemu built with plugin support (`-plugin` in
//! `qemu-aarch64 -h`), as Debian's is.
//!
//! The declarations below are QEMU's documented plugin API (include/qemu/qemu-plugin.h, API
//! version 1, QEMU 6.0 and later); the plugin is Rust because the project is.

#![allow(non_upper_case_globals, non_camel_case_types)]

use std::ffi::{c_char, c_int, c_uint, c_void, CStr};
use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

type qemu_plugin_id_t = u64;
#[repr(C)]
pub struct qemu_plugin_tb {
    _private: [u8; 0],
}
#[repr(C)]
pub struct qemu_info_t {
    _private: [u8; 0],
}

/// `enum qemu_plugin_op`: the only inline operation.
const QEMU_PLUGIN_INLINE_ADD_U64: c_int = 0;
/// The guest's `write` system call number (aarch64 and riscv64 generic table).
const SYS_WRITE_GENERIC: i64 = 64;

extern "C" {
    fn qemu_plugin_register_vcpu_tb_trans_cb(
        id: qemu_plugin_id_t,
        cb: extern "C" fn(qemu_plugin_id_t, *mut qemu_plugin_tb),
    );
    fn qemu_plugin_tb_n_insns(tb: *const qemu_plugin_tb) -> usize;
    fn qemu_plugin_register_vcpu_tb_exec_inline(
        tb: *mut qemu_plugin_tb,
        op: c_int,
        ptr: *mut c_void,
        imm: u64,
    );
    #[allow(clippy::type_complexity)]
    fn qemu_plugin_register_vcpu_syscall_cb(
        id: qemu_plugin_id_t,
        cb: extern "C" fn(qemu_plugin_id_t, c_uint, i64, u64, u64, u64, u64, u64, u64, u64, u64),
    );
    fn qemu_plugin_register_atexit_cb(
        id: qemu_plugin_id_t,
        cb: extern "C" fn(qemu_plugin_id_t, *mut c_void),
        userdata: *mut c_void,
    );
}

/// The plugin API version this plugin was written against.
#[no_mangle]
pub static qemu_plugin_version: c_int = 1;

/// Instructions executed so far (all vCPUs; the bench runs its measured work on one thread).
static COUNT: AtomicU64 = AtomicU64::new(0);
static MARKS: Mutex<Vec<(u64, u64)>> = Mutex::new(Vec::new());
static OUT: Mutex<Option<String>> = Mutex::new(None);

extern "C" fn on_translate(_id: qemu_plugin_id_t, tb: *mut qemu_plugin_tb) {
    // SAFETY: qemu passes a block under translation; the counter outlives every block.
    unsafe {
        let n = qemu_plugin_tb_n_insns(tb) as u64;
        qemu_plugin_register_vcpu_tb_exec_inline(
            tb,
            QEMU_PLUGIN_INLINE_ADD_U64,
            COUNT.as_ptr() as *mut c_void,
            n,
        );
    }
}

#[allow(clippy::too_many_arguments)]
extern "C" fn on_syscall(
    _id: qemu_plugin_id_t,
    _vcpu: c_uint,
    num: i64,
    a1: u64,
    a2: u64,
    a3: u64,
    _a4: u64,
    _a5: u64,
    _a6: u64,
    _a7: u64,
    _a8: u64,
) {
    if num == SYS_WRITE_GENERIC && a1 as i64 == -1 && a2 == 0 {
        let n = COUNT.load(Ordering::Relaxed);
        MARKS
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((a3, n));
    }
}

extern "C" fn on_exit(_id: qemu_plugin_id_t, _u: *mut c_void) {
    let marks = MARKS.lock().unwrap_or_else(|e| e.into_inner());
    let mut text = String::new();
    for (m, n) in marks.iter() {
        text.push_str(&format!("mark {m} {n}\n"));
    }
    text.push_str(&format!("total {}\n", COUNT.load(Ordering::Relaxed)));
    match OUT.lock().unwrap_or_else(|e| e.into_inner()).as_deref() {
        Some(p) => {
            if let Err(e) = std::fs::write(p, &text) {
                eprintln!("qemu-insn: cannot write {p}: {e}");
            }
        }
        None => {
            let _ = std::io::stderr().write_all(text.as_bytes());
        }
    }
}

/// Called by qemu when the plugin is loaded.
///
/// # Safety
/// qemu passes `argc` valid C strings in `argv`.
#[no_mangle]
pub unsafe extern "C" fn qemu_plugin_install(
    id: qemu_plugin_id_t,
    _info: *const qemu_info_t,
    argc: c_int,
    argv: *mut *mut c_char,
) -> c_int {
    for i in 0..argc.max(0) as usize {
        let arg = CStr::from_ptr(*argv.add(i)).to_string_lossy();
        match arg.split_once('=') {
            Some(("out", p)) => {
                *OUT.lock().unwrap_or_else(|e| e.into_inner()) = Some(p.to_string())
            }
            _ => {
                eprintln!("qemu-insn: unknown argument {arg} (known: out=PATH)");
                return -1;
            }
        }
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
    qemu_plugin_register_vcpu_syscall_cb(id, on_syscall);
    qemu_plugin_register_atexit_cb(id, on_exit, std::ptr::null_mut());
    0
}
