// The token prompt (the #token-dialog of index.html), shared by the live and the review page:
// shown when there is no token or the server refused it; a pasted token goes to sessionStorage
// and the page reloads at the same address.
import { sessionTokenStore } from '../token';

let tokenAsked = false;

export function askForToken(why?: string): void {
  const d = document.getElementById('token-dialog') as HTMLDialogElement;
  if (why) document.getElementById('token-why')!.textContent = why;
  if (!d.open) d.showModal();
  if (tokenAsked) return;
  tokenAsked = true;
  document.getElementById('token-form')!.addEventListener('submit', () => {
    const t = (document.getElementById('token-input') as HTMLInputElement).value.trim();
    if (!t) return;
    sessionTokenStore().set(t);
    location.reload();
  });
}
