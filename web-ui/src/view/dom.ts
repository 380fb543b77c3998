// Small DOM helpers for views refreshed several times a second: write only what changed, so
// an unchanged readout costs no style recalculation or layout.

export function setText(el: HTMLElement, text: string): void {
  if (el.textContent !== text) el.textContent = text;
}

export function setClass(el: HTMLElement, cls: string): void {
  if (el.className !== cls) el.className = cls;
}

export function setStyle(el: HTMLElement, prop: 'left' | 'width' | 'transform', value: string): void {
  if (el.style[prop] !== value) el.style[prop] = value;
}
