// Messages across the top of the page, one per key (a missing endpoint, a refused token, an
// e-stop the server refused, the teleop socket's last refusal, a failing recorder, a robot two
// agents claim), each set and cleared by key (the container is an aria-live region, so each is
// read out; a banner set again with the same words is left as it is, so it is read out once). The gravest come first (e-stop, error, warning, information), in the order they
// came within each kind, so that a safety message is not pushed down by news.

export type BannerKind = 'info' | 'warn' | 'error' | 'estop';

const RANK: Record<BannerKind, number> = { estop: 0, error: 1, warn: 2, info: 3 };

interface Handlers {
  action?: () => void;
  onDismiss?: () => void;
}

export class Banners {
  private readonly items = new Map<string, HTMLElement>();
  /** The newest handlers of each banner: its buttons call these, so that a banner set again
   * with the same words keeps its elements and still runs the newest code. */
  private readonly handlers = new Map<string, Handlers>();
  constructor(private readonly root: HTMLElement) {}

  set(
    key: string,
    kind: BannerKind,
    text: string,
    action?: { label: string; run: () => void },
    /** Told when the operator dismisses it (not when it is cleared by key). */
    onDismiss?: () => void,
  ): void {
    this.handlers.set(key, { action: action?.run, onDismiss });
    let el = this.items.get(key);
    // The same words again (an error frame repeated 30 times a second): nothing changes, and
    // the live region does not read it out again.
    const words = `${kind}\u0000${text}\u0000${action?.label ?? ''}`;
    if (el?.isConnected && el.dataset.words === words) return;
    if (!el) {
      el = document.createElement('div');
      el.dataset.banner = key;
      this.items.set(key, el);
    }
    if (el.dataset.kind !== kind || !el.isConnected) {
      el.dataset.kind = kind;
      // Before the first banner of a lesser kind.
      const after = [...this.root.children].find((b) => b !== el && RANK[(b as HTMLElement).dataset.kind as BannerKind] > RANK[kind]);
      if (after) this.root.insertBefore(el, after);
      else this.root.append(el);
    }
    el.className = `banner ${kind}`;
    el.dataset.words = words;
    const span = document.createElement('span');
    span.textContent = text;
    const parts: HTMLElement[] = [span];
    if (action) {
      const b = document.createElement('button');
      b.type = 'button';
      b.textContent = action.label;
      b.addEventListener('click', () => this.handlers.get(key)?.action?.());
      parts.push(b);
    }
    const close = document.createElement('button');
    close.type = 'button';
    close.textContent = 'Dismiss';
    close.className = 'subtle';
    close.addEventListener('click', () => {
      const told = this.handlers.get(key)?.onDismiss;
      this.clear(key);
      told?.();
    });
    parts.push(close);
    el.replaceChildren(...parts);
  }

  has(key: string): boolean {
    return this.items.has(key);
  }

  clear(key: string): void {
    this.items.get(key)?.remove();
    this.items.delete(key);
    this.handlers.delete(key);
  }
}
