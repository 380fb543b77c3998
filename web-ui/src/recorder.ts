// The session recorder's health on the live page, pure: from `recorder` in `GET /api/stats`,
// whether the "recording FAILING" banner shows and what it says. A banner the operator
// dismissed stays away until the recorder has been well again (the server's line names the
// file it last failed to create, so it changes at every retry). No DOM.
import type { RecorderStatus } from './types';

/** The banner's text for a reading: the server's own line while failing, else null. */
export function recorderWarning(rec: RecorderStatus | undefined): string | null {
  if (!rec || rec.status !== 'failing') return null;
  const first = rec.failures?.[0];
  return (
    rec.line ||
    `recording FAILING${first ? ` for ${first.robot} (${first.error})` : ''}; driving is not affected. Free space in the data directory or fix its permissions`
  );
}

export class RecorderAlert {
  private shown: string | null = null;
  private dismissed = false;

  /** What to do with the banner after a reading: a text to show, null to hide it, undefined
   * to leave it as it is (so an unchanged banner is not redrawn under the pointer). */
  update(rec: RecorderStatus | undefined): string | null | undefined {
    const text = recorderWarning(rec);
    if (text === null) {
      this.dismissed = false;
      if (this.shown === null) return undefined;
      this.shown = null;
      return null;
    }
    if (this.dismissed || text === this.shown) return undefined;
    this.shown = text;
    return text;
  }

  /** The operator dismissed the banner: not again while this failure lasts. */
  dismiss(): void {
    this.dismissed = true;
    this.shown = null;
  }

  /** Whether the banner is up. */
  get showing(): boolean {
    return this.shown !== null;
  }
}
