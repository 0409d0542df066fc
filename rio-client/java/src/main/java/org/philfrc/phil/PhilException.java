package org.philfrc.phil;

/** A {@link Phil} call that cannot go on: bad team number or address, started twice, closed. */
public final class PhilException extends RuntimeException {
  private static final long serialVersionUID = 1L;
  private final int code;

  public PhilException(int code, String message) {
    super(message + " (" + Phil.errorName(code) + ")");
    this.code = code;
  }

  /** One of the {@code Phil.ERR_*} codes. */
  public int code() {
    return code;
  }
}
