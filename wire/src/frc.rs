//! FRC network conventions.

/// phil's UDP port on the co-processor.
///
/// FRC reserves 5800–5810 for team use on the field network. 5800 is PhotonVision's web UI,
/// Limelight uses 5800, 5801, 5805 and 5807, and NT4 is 5810; 5808 collides with none of them.
pub const DEFAULT_PORT: u16 = 5808;

/// Highest team number that fits the `10.TE.AM.x` scheme (TE ≤ 255, AM ≤ 99).
pub const MAX_TEAM: u16 = 25599;

/// Host octet FRC convention gives the roboRIO (`10.TE.AM.2`).
pub const ROBORIO_HOST: u8 = 2;
/// Host octet we default the co-processor to (`10.TE.AM.11`, the first address FRC's network
/// guide suggests for co-processors outside the radio's DHCP range).
pub const COPROC_HOST: u8 = 11;

/// Why a team number was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BadTeam(pub u32);

impl core::fmt::Display for BadTeam {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "team number {} is not valid: FRC team numbers are 1..={MAX_TEAM}",
            self.0
        )
    }
}

/// Checks a team number.
pub fn check_team(team: u32) -> Result<u16, BadTeam> {
    if (1..=MAX_TEAM as u32).contains(&team) {
        Ok(team as u16)
    } else {
        Err(BadTeam(team))
    }
}

/// `10.TE.AM.host` for a team, e.g. team 1234 host 11 → 10.12.34.11.
pub fn team_ipv4(team: u32, host: u8) -> Result<[u8; 4], BadTeam> {
    let team = check_team(team)?;
    Ok([10, (team / 100) as u8, (team % 100) as u8, host])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn team_addresses() {
        assert_eq!(team_ipv4(1234, COPROC_HOST), Ok([10, 12, 34, 11]));
        assert_eq!(team_ipv4(254, ROBORIO_HOST), Ok([10, 2, 54, 2]));
        assert_eq!(team_ipv4(25599, 2), Ok([10, 255, 99, 2]));
        assert_eq!(team_ipv4(0, 2), Err(BadTeam(0)));
        assert_eq!(team_ipv4(25600, 2), Err(BadTeam(25600)));
    }
}
