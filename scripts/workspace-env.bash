# Sourced by the `pam` command and the Makefile: the environment `ros2 run`
# would have after `source pam_ws/install/setup.bash`, with the venv (an ament
# prefix holding rclpy and the standard messages) underneath.
# Expects $PAM_REPO to be the repository root.
pam_venv="$PAM_REPO/.venv"
pam_setup="$PAM_REPO/pam_ws/install/setup.bash"
if [ ! -f "$pam_setup" ]; then
  echo "pam: no built workspace at $PAM_REPO/pam_ws/install; run 'make setup' in $PAM_REPO" >&2
  return 2 2>/dev/null || exit 2
fi
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$pam_venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$pam_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
# shellcheck disable=SC1090
source "$pam_setup"
export PATH="$pam_venv/bin:$PATH"
export PAM_REPO
