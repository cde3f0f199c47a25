//! NIC interrupt coalescing on a live host: the ETHTOOL_GCOALESCE ioctl (no tool, no privilege
//! needed), else `ethtool -c` when it is installed, else an honest "not visible".

use crate::facts::Nic;
use crate::parse::{self, Coalesce};
use crate::sys;

/// Fills `coalesce` and `coalesce_source` of each NIC from the running kernel.
pub fn read_coalesce(nics: &mut [Nic]) {
    for nic in nics {
        let (c, source) = coalesce_of(&nic.name);
        nic.coalesce = c;
        nic.coalesce_source = source;
    }
}

fn coalesce_of(iface: &str) -> (Option<Coalesce>, String) {
    let ioctl_err = match sys::ethtool_gcoalesce(iface) {
        Ok(w) => return (Some(from_words(&w)), "ETHTOOL_GCOALESCE ioctl".to_string()),
        Err(e) => std::io::Error::from_raw_os_error(e),
    };
    match std::process::Command::new("ethtool")
        .arg("-c")
        .arg(iface)
        .output()
    {
        Ok(out) if out.status.success() => {
            match parse::ethtool_coalesce(&String::from_utf8_lossy(&out.stdout)) {
                Some(c) => (Some(c), "ethtool -c".to_string()),
                None => (
                    None,
                    "not visible: ethtool -c shows no rx fields".to_string(),
                ),
            }
        }
        _ => (
            None,
            format!("not visible: the ioctl failed ({ioctl_err}) and ethtool -c gave nothing"),
        ),
    }
}

/// The receive fields of `struct ethtool_coalesce` (rx_coalesce_usecs is word 1,
/// rx_max_coalesced_frames word 2, use_adaptive_rx_coalesce word 10).
pub(crate) fn from_words(w: &[u32; sys::ETHTOOL_COALESCE_WORDS]) -> Coalesce {
    Coalesce {
        adaptive_rx: Some(w[10] != 0),
        rx_usecs: Some(w[1]),
        rx_frames: Some(w[2]),
    }
}
